"""Inverse kinematics for a tool pose: damped least squares inside the joint limits.

Why our own loop: pinocchio gives FK, Jacobians and the SE(3) log; the 7-joint arm needs a
redundancy resolution (a preferred arm angle, i.e. the value of ``joint_7_r``) and restarts from
random seeds to get past joint limits, which is a few lines on top.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from plans.errors import GoalInCollisionError, UnreachableError
from plans.robot_model import RobotModel

CONVERGED_POSITION = 1e-6  # m: stop iterating below this
CONVERGED_ROTATION = 1e-6  # rad
POSITION_TOL = 1e-4  # m: what an accepted solution must meet (0.1 mm, inside the 0.5 mm target)
ROTATION_TOL = 1e-4  # rad (0.006°, inside the 0.1° target)


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray
    position_error: float  # m
    rotation_error: float  # rad
    iterations: int
    restarts: int


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation angle rad) between two 4×4 poses."""
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    c = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1) / 2
    return dp, float(np.arccos(np.clip(c, -1.0, 1.0)))


class IKSolver:
    """Tool-pose IK for :class:`RobotModel`.

    ``arm_angle``: the preferred ``joint_7_r`` value (rad); the null space of the task pulls
    toward it (and, weakly, toward mid-range on the other joints, away from the limits), so
    among the arm's self-motions the solver keeps the elbow where we want it.  With
    ``settle_iterations`` > 0 a converged solution is also moved along the self-motion toward
    that posture (slower; for goals, not for every step of a straight line).
    """

    def __init__(self, robot: RobotModel, *, arm_angle: float | None = None,
                 damping: float = 1e-3, max_iterations: int = 200, restarts: int = 40,
                 null_gain: float = 0.1, settle_iterations: int = 0, seed: int = 0):
        self.robot = robot
        mid = (robot.lower + robot.upper) / 2
        self.q_pref = mid.copy()
        if arm_angle is not None:
            self.q_pref[robot.arm_angle_index] = float(arm_angle)
        self.w_pref = np.full(7, 0.05)
        self.w_pref[robot.arm_angle_index] = 1.0
        self.damping = damping
        self.max_iterations = max_iterations
        self.restarts = restarts
        self.null_gain = null_gain
        self.settle_iterations = settle_iterations
        self.rng = np.random.default_rng(seed)
        self._span = robot.upper - robot.lower

    def _descend(self, oMdes: pin.SE3, q: np.ndarray, null_gain: float | None = None
                 ) -> tuple[np.ndarray, float, float, int]:
        """Damped least squares from ``q``; ``null_gain`` 0 keeps the self-motion where it is
        (for following a line from the previous solution)."""
        gain = self.null_gain if null_gain is None else null_gain
        r = self.robot
        m, d, fid = r.model, r.data, r.tcp_id
        lo, hi = r.lower, r.upper
        damp = self.damping**2 * np.eye(6)
        eye7 = np.eye(7)
        best, since = np.inf, 0
        best_any, q_best = np.inf, q
        it = 0
        for it in range(1, self.max_iterations + 1):
            pin.framesForwardKinematics(m, d, q)
            iMd = d.oMf[fid].actInv(oMdes)
            err = pin.log6(iMd).vector  # local-frame twist from the current to the target pose
            pe = float(np.sqrt(iMd.translation @ iMd.translation))
            re = float(np.sqrt(err[3:] @ err[3:]))
            if pe < CONVERGED_POSITION and re < CONVERGED_ROTATION:
                return q, pe, re, it
            score = pe + 0.1 * re
            if score < best_any:
                best_any, q_best = score, q.copy()
            if score < 0.9 * best:  # stagnating far from the target (no 10 % gain in 40
                best, since = score, 0  # iterations, still > 5 cm off): a hopeless seed
            else:
                since += 1
                if since > 40 and score > 0.05:
                    break
            J = pin.Jlog6(iMd.inverse()) @ pin.computeFrameJacobian(m, d, q, fid, pin.LOCAL)
            if gain:
                X = np.linalg.solve(J @ J.T + damp, np.column_stack([err, J]))
                dq = J.T @ X[:, 0]
                # redundancy: move toward the preferred posture inside the task's null space
                pull = self.w_pref * (self.q_pref - q) / self._span
                dq += gain * ((eye7 - J.T @ X[:, 1:]) @ pull)
            else:
                dq = J.T @ np.linalg.solve(J @ J.T + damp, err)
            step = np.max(np.abs(dq))
            if step > 0.5:
                dq *= 0.5 / step
            q = np.clip(q + dq, lo, hi)
        q = q_best  # the closest it came (descents can circle near a limit)
        pin.framesForwardKinematics(m, d, q)
        iMd = d.oMf[fid].actInv(oMdes)
        return q, float(np.linalg.norm(iMd.translation)), float(
            np.linalg.norm(pin.log3(iMd.rotation))), it

    def settle(self, oMdes: pin.SE3, q: np.ndarray, iterations: int = 40) -> np.ndarray:
        """Move a converged solution along the arm's self-motion toward the preferred posture
        (the arm angle first), keeping the tool on target; stops when the steps get small."""
        r = self.robot
        m, d, fid = r.model, r.data, r.tcp_id
        for _ in range(iterations):
            pin.framesForwardKinematics(m, d, q)
            iMd = d.oMf[fid].actInv(oMdes)
            err = pin.log6(iMd).vector
            J = pin.Jlog6(iMd.inverse()) @ pin.computeFrameJacobian(m, d, q, fid, pin.LOCAL)
            Jp = np.linalg.pinv(J, rcond=1e-4)
            pull = self.w_pref * (self.q_pref - q)
            step = Jp @ err + 0.5 * (np.eye(7) - Jp @ J) @ pull
            q_new = np.clip(q + step, r.lower, r.upper)
            if np.max(np.abs(q_new - q)) < 1e-4:
                return q_new
            q = q_new
        return q

    def _target(self, T_world_tcp) -> pin.SE3:
        T = np.linalg.inv(self.robot.T_world_base) @ np.asarray(T_world_tcp, dtype=np.float64)
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("the target pose's rotation is not a rotation matrix")
        return pin.SE3(R.copy(), T[:3, 3].copy())

    def seeds(self, q_seed=None):
        if q_seed is not None:
            yield np.clip(np.asarray(q_seed, dtype=np.float64), self.robot.lower, self.robot.upper)
        yield self.q_pref.copy()
        while True:
            yield self.rng.uniform(self.robot.lower, self.robot.upper)

    def solve(self, T_world_tcp, q_seed=None, *, accept: Callable[[np.ndarray], bool] | None = None,
              restarts: int | None = None) -> IKResult:
        """A configuration putting the TCP at ``T_world_tcp`` (4×4), or :class:`UnreachableError`.

        ``accept(q)`` may refuse a converged solution (say, one in collision); the solver then
        restarts from another seed.  ``q_seed`` (e.g. the current joints) is tried first.
        """
        oMdes = self._target(T_world_tcp)
        n = self.restarts if restarts is None else restarts
        best = (np.inf, None)
        refused = 0
        for k, q0 in enumerate(self.seeds(q_seed)):
            if k > n:
                break
            q, pe, re, it = self._descend(oMdes, q0.copy())
            if pe < POSITION_TOL and re < ROTATION_TOL:
                if self.settle_iterations:
                    q_s = self.settle(oMdes, q, self.settle_iterations)
                    q_s, pe_s, re_s, _ = self._descend(oMdes, q_s)
                    if pe_s < POSITION_TOL and re_s < ROTATION_TOL:
                        q, pe, re = q_s, pe_s, re_s
                if accept is None or accept(q):
                    return IKResult(q, pe, re, it, k)
                refused += 1
                continue
            score = pe + 0.1 * re
            if score < best[0]:
                best = (score, (pe, re))
        p = np.asarray(T_world_tcp)[:3, 3]
        if refused:
            raise GoalInCollisionError(
                f"IK: the tool pose at {np.round(p, 4).tolist()} is reachable, but all {refused} "
                f"solutions found were refused (collision or contact rule) in {n + 1} tries")
        pe, re = best[1] if best[1] is not None else (np.inf, np.inf)
        raise UnreachableError(
            f"IK: no configuration within the joint limits reaches the tool pose at "
            f"{np.round(p, 4).tolist()} (best of {n + 1} tries: {pe * 1000:.1f} mm, "
            f"{np.degrees(re):.2f}° off)")

    def solve_many(self, T_world_tcp, count: int, *, accept=None, tries: int | None = None,
                   min_separation: float = 0.2) -> list[IKResult]:
        """Up to ``count`` distinct accepted solutions, ≥ ``min_separation`` apart in joints."""
        oMdes = self._target(T_world_tcp)
        tries = self.restarts if tries is None else tries
        out: list[IKResult] = []
        for k, q0 in enumerate(self.seeds()):
            if k >= tries or len(out) >= count:
                break
            q, pe, re, it = self._descend(oMdes, q0.copy())
            if pe >= POSITION_TOL or re >= ROTATION_TOL:
                continue
            if any(np.linalg.norm(q - s.q) < min_separation for s in out):
                continue
            if accept is None or accept(q):
                out.append(IKResult(q, pe, re, it, k))
        return out
