"""A plan is data: timed joint segments, their contact rules, and the checks they passed.

Why a file: the station journals what it is about to run, an operator can look at it, and a
stored plan can be re-verified against the current world before anything moves (the plant may
have been moved since).  ``plan.json`` holds, per segment: its name and kind, the contact pairs
it allows, the planned joint waypoints, and the timed trajectory the arm executes (URDF joint
order, radians, seconds); plus the limits it was timed under and the checks run.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.interfaces import JointLimits, JointTrajectory
from plans.collision_world import CollisionWorld
from plans.errors import PlanVerificationError
from plans.motion_check import path_collisions
from plans.timing import limit_violations

FORMAT = "botany-bot/plan"
VERSION = 1


@dataclass
class PlanSegment:
    name: str  # "transit", "approach", "lift", "retreat" …
    kind: str  # "joint" (planned) or "cartesian" (straight tool line)
    allowed_contacts: frozenset  # of (link, obstacle)
    waypoints: np.ndarray  # (N, 7) planned path, linear between
    trajectory: JointTrajectory  # what the arm runs
    checks: dict = field(default_factory=dict)


@dataclass
class Plan:
    joint_names: tuple[str, ...]
    segments: list[PlanSegment]
    limits: JointLimits
    world_digest: str
    checks: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def q_start(self) -> np.ndarray:
        return self.segments[0].trajectory.positions[0]

    @property
    def duration(self) -> float:
        return float(sum(s.trajectory.times[-1] for s in self.segments))


def world_digest(world: CollisionWorld) -> str:
    """A fingerprint of the obstacles (names and boxes, to 0.1 mm) and the clearance."""
    h = hashlib.sha256()
    h.update(f"clearance={world.clearance:.4f};".encode())
    for o in sorted(world.obstacles, key=lambda o: o.name):
        h.update(o.name.encode())
        h.update(np.round(np.r_[o.lo, o.hi], 4).tobytes())
    return h.hexdigest()[:16]


def _lims(L: JointLimits) -> dict:
    return {k: np.asarray(getattr(L, k)).tolist()
            for k in ("lower", "upper", "velocity", "acceleration")}


def plan_to_dict(plan: Plan) -> dict:
    return {
        "format": FORMAT, "version": VERSION, "units": "SI (rad, s)",
        "joint_order": "URDF kinematic [1, 2, 7, 3, 4, 5, 6]",
        "joint_names": list(plan.joint_names),
        "limits": _lims(plan.limits),
        "world_digest": plan.world_digest,
        "checks": plan.checks, "meta": plan.meta,
        "segments": [{
            "name": s.name, "kind": s.kind,
            "allowed_contacts": sorted([list(p) for p in s.allowed_contacts]),
            "waypoints": np.asarray(s.waypoints).tolist(),
            "times": s.trajectory.times.tolist(),
            "positions": s.trajectory.positions.tolist(),
            "checks": s.checks,
        } for s in plan.segments],
    }


def plan_from_dict(d: dict, where: str = "plan") -> Plan:
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise PlanVerificationError(f"{where}: not a Botany-Bot plan (format {d.get('format')!r})"
                                    if isinstance(d, dict) else f"{where}: not a JSON object")
    if d.get("version") != VERSION:
        raise PlanVerificationError(f"{where}: plan version {d.get('version')} is not {VERSION}")
    try:
        L = d["limits"]
        limits = JointLimits(*(np.asarray(L[k], float)
                               for k in ("lower", "upper", "velocity", "acceleration")))
        segs = []
        for s in d["segments"]:
            segs.append(PlanSegment(
                name=str(s["name"]), kind=str(s["kind"]),
                allowed_contacts=frozenset(tuple(p) for p in s["allowed_contacts"]),
                waypoints=np.asarray(s["waypoints"], float),
                trajectory=JointTrajectory(s["times"], s["positions"]),
                checks=dict(s.get("checks", {}))))
        return Plan(tuple(d["joint_names"]), segs, limits, str(d["world_digest"]),
                    dict(d.get("checks", {})), dict(d.get("meta", {})))
    except (KeyError, TypeError, ValueError) as e:
        raise PlanVerificationError(f"{where}: malformed plan: {e}") from None


def write_plan(plan: Plan, path: Path | str) -> Path:
    """Write ``plan.json``; refuses to overwrite an existing file (plans are records)."""
    p = Path(path)
    if p.exists():
        raise FileExistsError(f"{p} exists; a plan is never overwritten")
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(json.dumps(plan_to_dict(plan), indent=1))
    tmp.replace(p)
    return p


def read_plan(path: Path | str) -> Plan:
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise PlanVerificationError(f"{p}: not valid JSON: {e}") from None
    return plan_from_dict(d, str(p))


def verify_plan(plan: Plan, world: CollisionWorld, limits: JointLimits | None = None, *,
                q_start=None, step: float = 0.005, start_tolerance: float = 1e-3) -> dict:
    """Re-check a plan against ``world`` (and the arm's ``limits``): raises
    :class:`PlanVerificationError` naming the first failure, else returns what was checked."""
    robot = world.robot
    if tuple(plan.joint_names) != tuple(robot.joint_names):
        raise PlanVerificationError(f"plan joints {plan.joint_names} are not the robot's "
                                    f"{robot.joint_names}")
    L = limits or plan.limits
    if q_start is not None:
        err = float(np.max(np.abs(plan.q_start - np.asarray(q_start, float))))
        if err > start_tolerance:
            raise PlanVerificationError(f"plan starts {err:.4f} rad away from the arm")
    prev = None
    states = 0
    for s in plan.segments:
        tr = s.trajectory
        if prev is not None and np.max(np.abs(tr.positions[0] - prev)) > 1e-6:
            raise PlanVerificationError(f"segment {s.name!r} does not start where the previous "
                                        f"one ends")
        bad = limit_violations(tr, L)
        if bad:
            raise PlanVerificationError(f"segment {s.name!r}: {', '.join(bad)}")
        hits = path_collisions(world, tr.positions, step, s.allowed_contacts)
        if hits:
            k, q, h = hits[0]
            raise PlanVerificationError(
                f"segment {s.name!r} collides near t={tr.times[k]:.3f} s: "
                f"{', '.join(f'{x.link}–{x.obstacle}' for x in h[:4])}")
        states += len(tr.positions)
        prev = tr.positions[-1]
    return {"limits": True, "collision_free_step_m": step, "segments": len(plan.segments),
            "world_digest_matches": plan.world_digest == world_digest(world),
            "trajectory_states": states}
