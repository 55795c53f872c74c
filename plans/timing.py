"""Time-optimal timing of a joint path with toppra, under the arm's speed and acceleration limits.

Why toppra: time-optimal path parametrisation under joint velocity and acceleration bounds is
its job.  Around it: the path is densified so toppra's spline stays on the checked straight
pieces, velocity limits shrink near the plant (``near_scale`` within ``near_distance`` of the
plant model, back to full at ``far_distance``), and the result is sampled on the controller's
250 Hz grid and checked numerically the way the arm checks it (finite differences, from rest
and back to rest).  Slightly slower beats refused: toppra works to ``safety`` × the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import toppra as ta
import toppra.algorithm as algo
import toppra.constraint as constraint
from scipy.spatial import cKDTree

from drivers.interfaces import JointLimits, JointTrajectory
from plans.errors import TimingError

CONTROL_RATE_HZ = 250.0

ta.setup_logging("WARNING")


@dataclass
class TimingSettings:
    dt: float = 1.0 / CONTROL_RATE_HZ
    safety: float = 0.95  # toppra works to this fraction of the limits
    densify: float = 0.01  # rad, most joint-space spacing of the spline's knots
    near_distance: float = 0.05  # m, TCP this close to the plant: near_scale × speed
    far_distance: float = 0.15  # m, from here on: full speed
    near_scale: float = 0.25
    grid_per_knot: int = 4  # toppra grid points per spline interval: limits hold between knots
    max_gridpoints: int = 4000
    limit_margin: float = 0.005  # rad: interior knots kept this far inside the joint limits


def densify(path: np.ndarray, spacing: float) -> np.ndarray:
    """Insert points along each straight piece so none is longer than ``spacing`` (rad, L∞)."""
    P = np.atleast_2d(np.asarray(path, float))
    out = [P[0]]
    for a, b in zip(P[:-1], P[1:], strict=True):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / spacing)))
        out += [a + (b - a) * k / n for k in range(1, n + 1)]
    return np.array(out)


def limit_violations(traj: JointTrajectory, limits: JointLimits, tol: float = 1e-9) -> list[str]:
    """What the arm's own check would refuse: position, velocity and acceleration limits on the
    waypoint grid (accelerations from rest before and to rest after, as the arm counts them)."""
    Q, t = traj.positions, traj.times
    out = []
    if np.any(Q < limits.lower - tol) or np.any(Q > limits.upper + tol):
        out.append("position limit")
    dt = np.diff(t)
    V = np.diff(Q, axis=0) / dt[:, None]
    v_ratio = np.max(np.abs(V) / limits.velocity)
    if v_ratio > 1 + tol:
        out.append(f"velocity {v_ratio:.3f} × limit")
    Vx = np.vstack([np.zeros(Q.shape[1]), V, np.zeros(Q.shape[1])])
    span = np.concatenate([[dt[0]], dt[:-1] + dt[1:], [dt[-1]]]) / 2
    A = np.diff(Vx, axis=0) / span[:, None]
    a_ratio = np.max(np.abs(A) / limits.acceleration)
    if a_ratio > 1 + tol:
        out.append(f"acceleration {a_ratio:.3f} × limit")
    return out


def speed_scale_profile(robot, path_fn, s_grid: np.ndarray, plant_points: np.ndarray,
                        st: TimingSettings) -> np.ndarray:
    """Velocity scale at each grid point from the TCP's distance to the plant model."""
    if plant_points is None or len(plant_points) == 0:
        return np.ones(len(s_grid))
    tree = cKDTree(plant_points)
    X = robot.tcp_position_batch(path_fn(s_grid))
    d, _ = tree.query(X)
    ramp = np.clip((d - st.near_distance) / max(st.far_distance - st.near_distance, 1e-9), 0, 1)
    return st.near_scale + (1 - st.near_scale) * ramp


def time_path(robot, path: np.ndarray, limits: JointLimits, *,
              plant_points: np.ndarray | None = None,
              settings: TimingSettings | None = None) -> JointTrajectory:
    """A :class:`JointTrajectory` along ``path`` (N, 7), at rest at both ends, on a uniform
    grid no coarser than ``settings.dt``, that passes :func:`limit_violations`."""
    st = settings or TimingSettings()
    P = densify(path, st.densify)
    if len(P) < 2 or np.max(np.abs(P[-1] - P[0])) < 1e-12 and len(P) == 2:
        raise TimingError("a path needs two distinct waypoints to be timed")
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    keep = np.r_[True, seg > 1e-12]
    P, seg = P[keep], seg[seg > 1e-12]
    if len(P) < 2:
        raise TimingError("the path does not move")
    # knots on a joint limit make the spline overshoot it; hold interior knots a hair inside
    # (the timed trajectory is collision-checked again by the caller)
    P[1:-1] = np.clip(P[1:-1], limits.lower + st.limit_margin, limits.upper - st.limit_margin)
    s_knots = np.r_[0.0, np.cumsum(seg)]
    s_knots /= s_knots[-1]
    spline = ta.SplineInterpolator(s_knots, P, bc_type="natural")
    per = max(1, min(st.grid_per_knot, st.max_gridpoints // max(len(P) - 1, 1)))
    grid = np.unique(np.concatenate([np.linspace(s_knots[k], s_knots[k + 1], per + 1)
                                     for k in range(len(P) - 1)]))
    scale = speed_scale_profile(robot, spline, grid, plant_points, st)
    vmax, amax = np.asarray(limits.velocity, float), np.asarray(limits.acceleration, float)
    safety = st.safety
    for _ in range(4):
        v = vmax * safety

        def vlim(s, v=v):
            k = np.interp(s, grid, scale)
            return np.stack([-v * k, v * k], axis=1)

        a = amax * safety
        cons = [constraint.JointVelocityConstraintVarying(vlim),
                constraint.JointAccelerationConstraint(np.stack([-a, a], axis=1))]
        inst = algo.TOPPRA(cons, spline, parametrizer="ParametrizeConstAccel", gridpoints=grid)
        jt = inst.compute_trajectory(0.0, 0.0)
        if jt is None:
            raise TimingError("toppra found no feasible timing for the path")
        T = float(jt.duration)
        n = max(2, int(np.ceil(T / st.dt)))
        t = np.linspace(0.0, T, n + 1)
        # the spline may overshoot a waypoint that sits on a joint limit by a hair: hold it
        # at the limit (the checks below and the collision re-check see the clipped path)
        Q = np.clip(np.asarray(jt(t)), limits.lower, limits.upper)
        Q[0], Q[-1] = P[0], P[-1]
        traj = JointTrajectory(t, Q)
        if not limit_violations(traj, limits):
            return traj
        safety *= 0.9
    raise TimingError(f"timing keeps breaking the limits: {limit_violations(traj, limits)}")
