"""The arm as the planner sees it: the URDF through pinocchio, link capsules, the ring TCP.

Why here and not in sim/: the controller plans with this model (the simulator has its own copy
of the same URDF for its twin); both read ``config/robots/yumi_right.urdf``, so they agree.
Joint vectors are in URDF kinematic order ``[1, 2, 7, 3, 4, 5, 6]`` (drivers/yumi_joint_order.py
maps to the controller's order).  Poses are 4×4, ``T_world_x`` = pose of x in the world frame;
the model's own root is ``yumi_base_link`` placed at ``T_world_base``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from drivers.config_files import config_path
from drivers.ring_tool import load_ring_tool_config
from drivers.urdf_geometry import read_link_capsules
from plans.errors import ModelError

ARM_ANGLE_JOINT = "joint_7_r"
"""The redundant joint (the controller's ``eax_a``): its value is the arm angle we prefer."""


class RobotModel:
    """Kinematics of the 7-joint arm: FK, Jacobians, link poses, capsules, limits.

    ``tool``: the ring tool geometry (``config/robots/ring_tool.yaml``); the URDF's ``tcp_frame``
    must agree with its ``T_flange_tcp`` (checked here, so a changed tool cannot drift silently).
    """

    def __init__(self, urdf: Path | str | None = None, *, T_world_base=None,
                 tcp_frame: str = "tcp_r", tool: dict | None = None):
        self.urdf_path = Path(urdf) if urdf is not None else config_path("robots",
                                                                         "yumi_right.urdf")
        try:
            self.model = pin.buildModelFromUrdf(str(self.urdf_path))
        except (RuntimeError, ValueError, OSError) as e:
            raise ModelError(f"{self.urdf_path}: cannot load the URDF: {e}") from None
        self.data = self.model.createData()
        if self.model.nq != 7:
            raise ModelError(f"{self.urdf_path}: expected a 7-joint arm, got nq={self.model.nq}")
        self.joint_names = tuple(self.model.names[1:])
        self.lower = np.array(self.model.lowerPositionLimit, dtype=np.float64)
        self.upper = np.array(self.model.upperPositionLimit, dtype=np.float64)
        self.velocity = np.array(self.model.velocityLimit, dtype=np.float64)
        self.arm_angle_index = self.joint_names.index(ARM_ANGLE_JOINT)
        if not self.model.existFrame(tcp_frame):
            raise ModelError(f"{self.urdf_path}: no frame {tcp_frame!r}")
        self.tcp_frame = tcp_frame
        self.tcp_id = self.model.getFrameId(tcp_frame)
        self.T_world_base = (np.eye(4) if T_world_base is None
                             else np.asarray(T_world_base, dtype=np.float64))
        bodies = [f for f in self.model.frames if f.type == pin.FrameType.BODY]
        self.frame_ids = {f.name: self.model.getFrameId(f.name) for f in bodies}
        self.parent_joint = {f.name: int(f.parentJoint) for f in bodies}
        self.capsules = read_link_capsules(self.urdf_path)
        self.tool = tool if tool is not None else load_ring_tool_config()
        flange = self.tool.get("mount_frame", "gripper_r_base")
        if flange not in self.frame_ids:
            raise ModelError(f"{self.urdf_path}: no tool mount frame {flange!r}")
        self.flange_frame = flange
        T_fl_tcp = self._local(np.zeros(7), flange, tcp_frame)
        if not np.allclose(T_fl_tcp, self.tool["T_flange_tcp"], atol=1e-6):
            raise ModelError(f"{self.urdf_path}: frame {tcp_frame!r} disagrees with the ring "
                             f"tool's T_flange_tcp; fix one of them")
        self.tool_links = tuple(self.tool.get("links", ["ring_tool"]))
        self.lever = self._joint_levers()
        moving = [c for c in self.capsules if not self.is_static(c.link)]
        links = sorted({c.link for c in moving}, key=lambda n: self.frame_ids[n])
        self._moving_fids = [self.frame_ids[n] for n in links]
        self._moving_idx = np.array([links.index(c.link) for c in moving])
        self._moving_a = np.array([c.a for c in moving])
        self._moving_b = np.array([c.b for c in moving])

    # ---- kinematics --------------------------------------------------------------------
    def _q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"a configuration needs 7 finite joint values, got {q}")
        return q

    def _local(self, q, a: str, b: str) -> np.ndarray:
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        oMa = self.data.oMf[self.model.getFrameId(a)]
        oMb = self.data.oMf[self.model.getFrameId(b)]
        return (oMa.inverse() * oMb).homogeneous

    def within_limits(self, q, tol: float = 1e-9) -> bool:
        q = self._q(q)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def fk(self, q, frame: str | None = None) -> np.ndarray:
        """``T_world_frame`` (default: the TCP) at ``q``."""
        fid = self.tcp_id if frame is None else self.model.getFrameId(frame)
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        return self.T_world_base @ self.data.oMf[fid].homogeneous

    def fk_base(self, q, frame: str | None = None) -> pin.SE3:
        """The frame's pose in ``yumi_base_link`` as a pinocchio SE3 (what IK works with)."""
        fid = self.tcp_id if frame is None else self.model.getFrameId(frame)
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        return self.data.oMf[fid].copy()

    def link_poses(self, q) -> dict[str, np.ndarray]:
        """``T_world_link`` of every body frame (links, flange, tool, TCP) at ``q``."""
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        oMf = self.data.oMf
        return {n: self.T_world_base @ oMf[i].homogeneous for n, i in self.frame_ids.items()}

    def jacobian(self, q, frame: str | None = None,
                 reference: pin.ReferenceFrame = pin.LOCAL_WORLD_ALIGNED) -> np.ndarray:
        """6×7 frame Jacobian ``[v; ω]``; with LOCAL_WORLD_ALIGNED, axes are the world's."""
        fid = self.tcp_id if frame is None else self.model.getFrameId(frame)
        J = pin.computeFrameJacobian(self.model, self.data, self._q(q), fid, reference)
        if reference == pin.LOCAL:
            return J
        R = self.T_world_base[:3, :3]
        return np.vstack([R @ J[:3], R @ J[3:]])

    def tcp_position_batch(self, Q: np.ndarray) -> np.ndarray:
        """TCP positions in the world for many configurations (N, 7) → (N, 3)."""
        return np.array([self.fk(q)[:3, 3] for q in np.atleast_2d(Q)])

    def T_flange_link(self, link: str) -> np.ndarray:
        """A tool link's frame in the flange frame (rigid: the tool is fixed to the flange)."""
        return self._local(np.zeros(7), self.flange_frame, link)

    # ---- geometry ----------------------------------------------------------------------
    def is_static(self, link: str) -> bool:
        """Links that no joint moves (the body)."""
        return self.parent_joint.get(link, 0) == 0

    def capsules_world(self, q, poses: dict[str, np.ndarray] | None = None):
        """``[(capsule, p0_world, p1_world)]`` for every capsule at ``q``."""
        poses = self.link_poses(q) if poses is None else poses
        out = []
        for c in self.capsules:
            T = poses[c.link]
            out.append((c, T[:3, :3] @ c.a + T[:3, 3], T[:3, :3] @ c.b + T[:3, 3]))
        return out

    def frames_world(self, q, frame_ids) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (F, 3, 3) and translations (F, 3) of ``frame_ids`` at ``q``: one
        forward-kinematics pass, batched for the collision and motion checks' hot loops."""
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        oMf = self.data.oMf
        R = np.empty((len(frame_ids), 3, 3))
        t = np.empty((len(frame_ids), 3))
        for k, fid in enumerate(frame_ids):
            M = oMf[fid]
            R[k], t[k] = M.rotation, M.translation
        Rb, tb = self.T_world_base[:3, :3], self.T_world_base[:3, 3]
        return Rb @ R, t @ Rb.T + tb

    def surface_points(self, q) -> np.ndarray:
        """World positions of both ends of every moving capsule, (2C, 3), capsule order:
        what motion checks measure (the ring's ends bound the TCP's motion too)."""
        R, t = self.frames_world(q, self._moving_fids)
        Rc, tc = R[self._moving_idx], t[self._moving_idx]
        A = (Rc @ self._moving_a[:, :, None])[:, :, 0] + tc
        B = (Rc @ self._moving_b[:, :, None])[:, :, 0] + tc
        return np.vstack([A, B])

    def _joint_levers(self) -> np.ndarray:
        """Per joint, an upper bound on how far any robot surface point is from its axis.

        Bound: the distance from the joint origin to each capsule end after it, plus the radius,
        summed along the chain (triangle inequality), so it holds in every configuration.  A
        joint-space step ``dq`` moves every point of the robot by at most ``Σ |dq_j| lever_j``.
        """
        m = self.model
        q0 = pin.neutral(m)
        pin.forwardKinematics(m, self.data, q0)
        levers = np.zeros(7)
        for j in range(1, m.njoints):
            # chain distances below joint j: sum of joint-to-joint offsets to each descendant
            reach = 0.0
            for c in self.capsules:
                jc = self.parent_joint[c.link]
                if jc == 0 or not self._descends(jc, j):
                    continue
                d = self._chain_length(j, jc) + max(np.linalg.norm(c.a), np.linalg.norm(c.b))
                reach = max(reach, d + c.radius)
            levers[j - 1] = reach
        return levers

    def _descends(self, child: int, ancestor: int) -> bool:
        while child != 0:
            if child == ancestor:
                return True
            child = self.model.parents[child]
        return False

    def _chain_length(self, ancestor: int, joint: int) -> float:
        """Sum of the joint-origin offsets from ``ancestor`` down to ``joint``."""
        total, j = 0.0, joint
        while j != ancestor:
            total += float(np.linalg.norm(self.model.jointPlacements[j].translation))
            j = self.model.parents[j]
        return total

    def max_point_motion(self, q0, q1) -> float:
        """Upper bound on how far any robot point moves going straight from ``q0`` to ``q1``."""
        return float(np.abs(np.asarray(q1) - np.asarray(q0)) @ self.lever)
