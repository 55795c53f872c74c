"""The simulated YuMi right arm and its ring tool: twins of ``Arm`` and ``InspectionTool``.

The twin behaves like the real driver where the controller can tell: it refuses a trajectory
that would break a joint, speed, acceleration or workspace limit before anything moves
(:class:`SafetyViolation`), steps accepted trajectories at the 250 Hz control rate on a
simulated clock, asks the world each tick what the links touch, and stops on a contact that was
not allowed (:class:`ContactDetected`).  Kinematics come from ``config/robots/yumi_right.urdf``
through pinocchio; link capsules come from that URDF's collision cylinders.
"""

from __future__ import annotations

import threading
import time
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Protocol

import numpy as np
import pinocchio as pin

from drivers.config_files import config_path
from drivers.interfaces import (
    Arm,
    ArmStatus,
    Contact,
    ContactDetected,
    DeviceFault,
    DeviceState,
    DeviceTimeout,
    InspectionTool,
    JointLimits,
    JointTrajectory,
    SafetyViolation,
)
from drivers.ring_tool import load_ring_tool_config
from drivers.urdf_geometry import read_link_capsules
from sim.clock import SimClock
from sim.contacts import Capsule, Obstacle, capsule_contacts
from sim.faults import FaultPlan

CONTROL_RATE_HZ = 250.0
"""EGM's usual rate; trajectories are checked and stepped on this grid."""

DEFAULT_ACCEL_PER_VELOCITY = 1.0
"""Default acceleration limit = URDF speed limit × this (1/s): full speed in one second."""


class ArmEnvironment(Protocol):
    """What the simulated world offers the arm: called every control tick while it moves.

    ``t`` is seconds since the trajectory started, ``q`` the joints (URDF order),
    ``T_world_links`` every link frame's pose (including ``tcp_r``), ``T_world_tcp`` the TCP's.
    Returns what the links touch now (the world may also deform things: leaves being lifted).
    """

    def on_arm_motion(self, t: float, q: np.ndarray, T_world_links: dict[str, np.ndarray],
                      T_world_tcp: np.ndarray) -> list[Contact]: ...


class _ContactRule:
    """Which contacts a trajectory may make: object patterns, or ``link:object`` patterns."""

    def __init__(self, entries: tuple[str, ...]):
        self.entries = [e.split(":", 1) if ":" in e else ("*", e) for e in entries]

    def permits(self, c: Contact) -> bool:
        return any(fnmatchcase(c.link, lp) and fnmatchcase(c.obj, op) for lp, op in self.entries)


class SimArm(Arm):
    """The YuMi right arm twin.  Positions in URDF kinematic order (1, 2, 7, 3, 4, 5, 6), radians.

    ``T_world_base``: pose of ``yumi_base_link`` in the station world.  ``speed_scale`` (≤ 1)
    scales the URDF speed limits; ``acceleration`` (7,) are the configured limits (rad/s²);
    ``workspace`` is a world box ``(lo, hi)`` the TCP and every moving capsule endpoint must stay
    in (default: 0.8 m either side of the base, from the base plane to 1.2 m above it).
    ``clock`` (the world's :class:`SimClock`) is advanced tick by tick, and paces motion to the
    wall clock when it is realtime; without one, ``realtime=True`` paces it.  ``faults`` lets
    tests make ``execute`` time out or fail like the real link would.
    """

    def __init__(self, name: str = "yumi_right", *, urdf: Path | str | None = None,
                 T_world_base=None, q0=None, speed_scale: float = 1.0, acceleration=None,
                 workspace=None, env: ArmEnvironment | None = None, realtime: bool = False,
                 tcp_frame: str = "tcp_r", tool_links: tuple[str, ...] = ("ring_tool",),
                 start_tolerance: float = 1e-3, clock: SimClock | None = None,
                 faults: FaultPlan | None = None):
        super().__init__(name)
        self.urdf_path = (Path(urdf) if urdf is not None
                          else config_path("robots", "yumi_right.urdf"))
        self.model = pin.buildModelFromUrdf(str(self.urdf_path))
        self._data = self.model.createData()
        if self.model.nq != 7:
            raise ValueError(f"{self.urdf_path}: expected a 7-joint arm, got nq={self.model.nq}")
        self._joint_names = tuple(self.model.names[1:])
        bodies = [f for f in self.model.frames if f.type == pin.FrameType.BODY]
        self._frame_ids = {f.name: self.model.getFrameId(f.name) for f in bodies}
        self._static_links = {f.name for f in bodies if f.parentJoint == 0}
        if tcp_frame not in self._frame_ids:
            raise ValueError(f"{self.urdf_path}: no frame {tcp_frame!r}")
        self.tcp_frame = tcp_frame
        self.tool_links = tuple(tool_links)
        self._capsules = read_link_capsules(self.urdf_path)

        self.T_world_base = np.eye(4) if T_world_base is None else np.asarray(T_world_base, float)
        if not (0 < speed_scale <= 1):
            raise ValueError(f"speed_scale must be in (0, 1], got {speed_scale}")
        self.speed_scale = float(speed_scale)
        self.urdf_velocity = np.array(self.model.velocityLimit, dtype=np.float64)
        acc = (self.urdf_velocity * DEFAULT_ACCEL_PER_VELOCITY if acceleration is None
               else np.broadcast_to(np.asarray(acceleration, dtype=np.float64), (7,)).copy())
        if np.any(acc <= 0):
            raise ValueError("acceleration limits must be positive")
        self._limits = JointLimits(
            lower=np.array(self.model.lowerPositionLimit, dtype=np.float64),
            upper=np.array(self.model.upperPositionLimit, dtype=np.float64),
            velocity=self.urdf_velocity * self.speed_scale,
            acceleration=acc,
        )
        if workspace is None:
            o = self.T_world_base[:3, 3]
            workspace = (o + [-0.8, -0.8, 0.0], o + [0.8, 0.8, 1.2])
        self.workspace = (np.asarray(workspace[0], float), np.asarray(workspace[1], float))
        self.env = env
        self.realtime = realtime
        self.start_tolerance = start_tolerance
        self.clock = clock
        self.faults = faults or FaultPlan()

        self._q = np.zeros(7) if q0 is None else np.asarray(q0, dtype=np.float64).copy()
        self._check_positions(self._q[None], np.zeros(1), "q0")
        self._moving = False
        self._contacts: tuple[Contact, ...] = ()
        self._estop = threading.Event()
        self._lock = threading.Lock()
        self._tools: list[SimRingTool] = []

    # ---- Device ------------------------------------------------------------------------
    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def state(self) -> DeviceState:
        if not self.connected:
            return DeviceState.DISCONNECTED
        if self._estop.is_set():
            return DeviceState.ESTOPPED
        return DeviceState.BUSY if self._moving else DeviceState.READY

    # ---- model -------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._joint_names

    @property
    def limits(self) -> JointLimits:
        """Position limits from the URDF; velocity = URDF speed × speed_scale (what is enforced)."""
        return self._limits

    @property
    def link_names(self) -> tuple[str, ...]:
        return tuple(self._frame_ids)

    def link_transforms(self, q=None) -> dict[str, np.ndarray]:
        """World pose (4×4) of every link frame, ``tcp_r`` included, at ``q`` (default: now)."""
        q = self._q if q is None else np.asarray(q, dtype=np.float64)
        pin.framesForwardKinematics(self.model, self._data, q)
        oMf = self._data.oMf
        return {n: self.T_world_base @ oMf[i].homogeneous for n, i in self._frame_ids.items()}

    def frame_pose(self, frame: str, q=None) -> np.ndarray:
        """World pose (4×4) of one link frame."""
        q = self._q if q is None else np.asarray(q, dtype=np.float64)
        pin.framesForwardKinematics(self.model, self._data, q)
        return self.T_world_base @ self._data.oMf[self._frame_ids[frame]].homogeneous

    def tcp_pose(self, q=None) -> np.ndarray:
        return self.frame_pose(self.tcp_frame, q)

    def capsules_from_poses(self, T_world_links: dict[str, np.ndarray],
                            include_static: bool = False) -> list[Capsule]:
        """Link capsules ``(link, p0_world, p1_world, radius)`` for given link poses."""
        out = []
        for c in self._capsules:
            if c.link in self._static_links and not include_static:
                continue
            T = T_world_links[c.link]
            R, t = T[:3, :3], T[:3, 3]
            out.append((c.link, R @ c.a + t, R @ c.b + t, c.radius))
        return out

    def link_capsules(self, q=None, include_static: bool = False) -> list[Capsule]:
        """Capsules of the moving links (and of the body with ``include_static``) at ``q``."""
        return self.capsules_from_poses(self.link_transforms(q), include_static)

    # ---- readback ----------------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        self._require_connected()
        return self._q.copy()

    def current_q(self) -> np.ndarray:
        """Sim only: where the joints are now, connected or not (what the cameras see)."""
        return self._q.copy()

    def status(self) -> ArmStatus:
        self._require_connected()
        return ArmStatus(q=self._q.copy(), moving=self._moving, state=self.state(),
                         contacts=self._contacts)

    def attach_tool(self, tool: SimRingTool) -> None:
        """Feed ``tool`` the contacts of its links every tick."""
        self._tools.append(tool)

    def teleport(self, q) -> None:
        """Sim only: put the arm at ``q`` without moving through space (scene setup)."""
        q = np.asarray(q, dtype=np.float64).reshape(7)
        self._check_positions(q[None], np.zeros(1), "teleport")
        with self._lock:
            if self._moving:
                raise SafetyViolation(self.name, "cannot teleport while moving")
            self._q = q.copy()

    # ---- safety checks -----------------------------------------------------------------
    def _violation(self, msg: str) -> SafetyViolation:
        return SafetyViolation(self.name, msg + "; nothing moved")

    def _check_positions(self, Q: np.ndarray, times: np.ndarray, what: str) -> None:
        lo, hi = self._limits.lower, self._limits.upper
        bad = (Q < lo - 1e-9) | (Q > hi + 1e-9)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            side, lim = ("lower", lo[j]) if Q[i, j] < lo[j] else ("upper", hi[j])
            raise self._violation(f"{what}: {self._joint_names[j]} = {Q[i, j]:.4f} rad at "
                                  f"t={times[i]:.3f} s is beyond its {side} limit {lim:.4f} rad")

    def _samples(self, traj: JointTrajectory) -> tuple[np.ndarray, np.ndarray]:
        """The 250 Hz control ticks (and the final time) and the interpolated joints there."""
        T = traj.times[-1]
        n = int(np.ceil(T * CONTROL_RATE_HZ - 1e-9))
        ts = np.append(np.arange(n) / CONTROL_RATE_HZ, T)
        Q = np.stack([np.interp(ts, traj.times, traj.positions[:, j]) for j in range(7)], axis=1)
        return ts, Q

    def validate(self, traj: JointTrajectory, q_start=None) -> tuple[np.ndarray, np.ndarray]:
        """Raise :class:`SafetyViolation` if ``traj`` breaks a limit; return its control ticks.

        Accelerations are estimated on the waypoint grid (the change of segment speed over the
        mean of the two segment durations), with the arm at rest before and after: the first and
        last segments' speeds count as accelerations from and to rest.
        """
        Q, t = traj.positions, traj.times
        if Q.shape[1] != 7:
            raise self._violation(f"trajectory has {Q.shape[1]} joints, the arm has 7")
        q0 = self._q if q_start is None else np.asarray(q_start, dtype=np.float64)
        err = np.abs(Q[0] - q0)
        if err.max() > self.start_tolerance:
            j = int(np.argmax(err))
            raise self._violation(f"trajectory starts {err[j]:.4f} rad away from the arm on "
                                  f"{self._joint_names[j]} (tolerance {self.start_tolerance})")
        self._check_positions(Q, t, "position limit")
        dt = np.diff(t)
        V = np.diff(Q, axis=0) / dt[:, None]
        vmax = self._limits.velocity
        bad = np.abs(V) > vmax * (1 + 1e-9)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise self._violation(
                f"velocity limit: {self._joint_names[j]} moves at {abs(V[i, j]):.4f} rad/s over "
                f"t={t[i]:.3f}–{t[i + 1]:.3f} s, limit {vmax[j]:.4f} rad/s "
                f"(URDF × speed_scale {self.speed_scale})")
        Vx = np.vstack([np.zeros(7), V, np.zeros(7)])
        span = np.concatenate([[dt[0]], dt[:-1] + dt[1:], [dt[-1]]]) / 2
        A = np.diff(Vx, axis=0) / span[:, None]
        amax = self._limits.acceleration
        bad = np.abs(A) > amax * (1 + 1e-9) + 1e-12
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise self._violation(f"acceleration limit: {self._joint_names[j]} accelerates at "
                                  f"{abs(A[i, j]):.3f} rad/s² at t={t[i]:.3f} s, "
                                  f"limit {amax[j]:.3f} rad/s²")
        ts, Qs = self._samples(traj)
        lo, hi = self.workspace
        for k in range(len(ts)):
            poses = self.link_transforms(Qs[k])
            caps = self.capsules_from_poses(poses)
            names = ["TCP"] + [c[0] for c in caps for _ in (0, 1)]
            pts = np.array([poses[self.tcp_frame][:3, 3]] + [p for c in caps for p in c[1:3]])
            out = np.any((pts < lo - 1e-9) | (pts > hi + 1e-9), axis=1)
            if out.any():
                i = int(np.argmax(out))
                raise self._violation(
                    f"workspace: {names[i]} reaches {np.round(pts[i], 4).tolist()} at "
                    f"t={ts[k]:.3f} s, outside the box {lo.tolist()}..{hi.tolist()}")
        return ts, Qs

    # ---- motion ------------------------------------------------------------------------
    def execute(self, trajectory: JointTrajectory, allowed_contacts: tuple[str, ...] = (),
                timeout: float | None = None) -> ArmStatus:
        """Check, then step ``trajectory`` at 250 Hz; stop on a contact not in ``allowed_contacts``.

        Entries are shell patterns (fnmatch) on the touched object, or ``"link:object"`` on
        both: ``"ring_tool:leaf-*"`` lets the tool (only) touch leaves — what a controller can
        ask of a real arm, whose force supervision cannot tell one leaf from another.

        A non-allowed contact the arm already has at the start (say, after a contact stop) is
        tolerated while it gets no deeper, so the arm can back out of it.
        """
        self._require_connected()
        if self._estop.is_set():
            raise self._violation("e-stopped: call reset_estop() first")
        self._check_interlocks("execute")
        ts, Qs = self.validate(trajectory)
        self.faults.check(self.name, "execute", timeout)
        if timeout is not None and ts[-1] > timeout:
            raise DeviceTimeout(self.name, f"trajectory lasts {ts[-1]:.3f} s, longer than the "
                                           f"timeout {timeout} s; nothing moved")
        with self._lock:
            if self._moving:
                raise self._violation("busy: another trajectory is executing")
            self._moving = True
        allowed = _ContactRule(allowed_contacts)
        start_depth: dict[tuple[str, str], float] | None = None
        wall0 = time.monotonic()
        t_prev = 0.0
        try:
            for k, (t, q) in enumerate(zip(ts, Qs, strict=True)):
                if self.clock is not None:
                    self.clock.advance(t - t_prev)
                elif self.realtime:
                    self._estop.wait(max(0.0, wall0 + t - time.monotonic()))
                t_prev = t
                if self._estop.is_set():
                    raise DeviceFault(self.name, f"e-stopped at t={t:.3f} s; arm halted")
                self._q = q.copy()
                contacts = self._sense(t, q)
                bad = [c for c in contacts if not allowed.permits(c)]
                if start_depth is None:
                    start_depth = {(c.link, c.obj): c.depth for c in bad}
                bad = [c for c in bad if c.depth > start_depth.get((c.link, c.obj), -1.0) + 1e-4]
                if bad:
                    what = ", ".join(f"{c.link}–{c.obj} ({c.depth * 1000:.1f} mm)" for c in bad)
                    raise ContactDetected(self.name, f"contact at t={t:.3f} s: {what}; arm "
                                                     f"stopped at step {k}", contacts=bad)
                if self._estop.is_set():
                    raise DeviceFault(self.name, f"e-stopped at t={t:.3f} s; arm halted")
        finally:
            self._moving = False
        return self.status()

    def _sense(self, t: float, q: np.ndarray) -> list[Contact]:
        """Ask the world what the links touch at this tick; record it for status and the tool."""
        contacts: list[Contact] = []
        if self.env is not None:
            poses = self.link_transforms(q)
            T_tcp = poses[self.tcp_frame]
            contacts = list(self.env.on_arm_motion(float(t), q.copy(), poses, T_tcp))
        self._contacts = tuple(contacts)
        for tool in self._tools:
            tool._feed(tuple(c for c in contacts if c.link in tool.links))
        return contacts

    def stop(self) -> None:
        """E-stop: halt at the next tick, refuse motion until :meth:`reset_estop`; never raises."""
        self._estop.set()

    def reset_estop(self) -> None:
        self._estop.clear()


class ObstacleEnvironment:
    """A plain :class:`ArmEnvironment`: fixed obstacles, contacts from the arm's capsules."""

    def __init__(self, arm: SimArm, obstacles: list[Obstacle]):
        self.arm = arm
        self.obstacles = list(obstacles)

    def on_arm_motion(self, t, q, T_world_links, T_world_tcp) -> list[Contact]:
        return capsule_contacts(self.arm.capsules_from_poses(T_world_links), self.obstacles)


class SimRingTool(InspectionTool):
    """The ring tool twin: its TCP from ``ring_tool.yaml``; what its links touch, fed by the arm."""

    def __init__(self, name: str = "ring_tool", arm: SimArm | None = None,
                 config: Path | str | None = None):
        super().__init__(name)
        self.geometry = load_ring_tool_config(config)
        self.links = tuple(self.geometry.get("links", ["ring_tool"]))
        self._contacts: tuple[Contact, ...] = ()
        if arm is not None:
            arm.attach_tool(self)

    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def state(self) -> DeviceState:
        return DeviceState.READY if self.connected else DeviceState.DISCONNECTED

    def tcp(self) -> np.ndarray:
        """``T_flange_tcp`` (4×4); static calibration data, so readable before connect."""
        return self.geometry["T_flange_tcp"].copy()

    def contacts(self) -> tuple[Contact, ...]:
        """The tool links' contacts at the arm's latest control tick."""
        self._require_connected()
        return self._contacts

    def _feed(self, contacts: tuple[Contact, ...]) -> None:
        self._contacts = contacts
