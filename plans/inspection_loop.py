"""One leaf's inspection as step methods the station (or a bench) drives: choose → align →
position → manipulate → capture → retract → adjust (retry) …

Why steps, and devices only through ``call``: the station journals every device command through
its bus (``call(device, method, *args, **kwargs)``) and may be killed between any two steps; a
bench passes a direct call.  The state needed to continue a leaf (attempts so far, the current
π and its plan) goes to ``to_json`` and comes back through ``from_json``.

Safety: the plate turns only with the arm parked (align checks the plan's start pose against
the arm; the turntable's own interlock refuses otherwise); every arm segment runs with the
contact rule of its plan (the ring may touch the target leaf only); an unexpected contact makes
the arm raise ContactDetected — the arm then backs out along the way it came and parks, and the
error goes up to the caller with the leaf's outcome set to "stopped".
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from drivers.interfaces import ContactDetected, DeviceError, JointTrajectory
from plans.inspection_policy import (
    Candidate,
    InspectionChoice,
    InspectionContext,
    InspectionParams,
    Skip,
    choose,
    motion_for,
    rest_contact_of,
    with_fitted_hinge,
)
from plans.plan_file import plan_from_dict, plan_to_dict
from plans.primitives import ToolPlacement, leaf_model
from plans.timing import time_path

PARK_TOLERANCE = 0.01  # rad: the arm counts as parked this close to q_park (every joint)
ANGLE_TOLERANCE = np.radians(0.5)  # the plate must land this close to the planned θ
PRESS = ("lift", "push")
HINGE_REACH = 0.05  # m: a hinge is fitted up to this far beyond the twin's petiole start
HINGE_STEP = 0.005  # m: along that line, in these steps
RELEASE = ("lower", "release")


class InspectionStateError(RuntimeError):
    """A step was called out of order (e.g. manipulate before position)."""


def _reverse(traj: JointTrajectory) -> JointTrajectory:
    """The same motion backwards (rest to rest, so the mirrored timing is as valid)."""
    T = traj.times[-1]
    return JointTrajectory(T - traj.times[::-1], traj.positions[::-1].copy())


class LeafInspection:
    """The per-leaf loop of the paper, closed: measured coverage below ``threshold`` → adjust
    and retry, up to ``attempts`` motions."""

    def __init__(self, ctx: InspectionContext, leaf_id: int, mode: str = "auto",
                 threshold: float = 0.75, attempts: int = 3):
        if not 0 < threshold <= 1:
            raise ValueError(f"coverage threshold must be in (0, 1], got {threshold}")
        if attempts < 1:
            raise ValueError(f"attempts must be ≥ 1, got {attempts}")
        self.ctx, self.leaf_id, self.mode = ctx, int(leaf_id), mode
        self.threshold, self.attempts = float(threshold), int(attempts)
        self.choice: InspectionChoice | None = None
        self.skip: Skip | None = None
        self.history: list[dict] = []  # one entry per attempt
        self.tried: set = set()
        self.done_segments: list[str] = []
        self.angle: float | None = None  # plate encoder angle after align
        self.before: np.ndarray | None = None
        self.outcome: str = "pending"  # pending | observed | below_threshold | skipped | stopped
        self._prefer: dict = {}
        self._avoid: set = set()  # (θ, placement) the leaf did not follow; (None, placement)
        # one it slipped off, at every θ
        self._min_beta = 0.0
        self._hinge = 0  # hinge hypothesis planned under
        self._slips = 0  # slips under it so far
        self._fitted_hinge: np.ndarray | None = None  # fitted to an attempt (_refit_hinge)
        self._made: set = set()  # motions made (inspection_policy.made_key)

    # ---- planning --------------------------------------------------------------------------
    def choose(self) -> InspectionChoice | Skip:
        t0 = time.perf_counter()
        # each attempt's plan from its own random streams: the same after a resume from JSON
        self.ctx.reseed(self.leaf_id, len(self.history), len(self.tried))
        r = choose(self.ctx, self.leaf_id, self.mode, exclude=frozenset(self.tried),
                   min_beta=self._min_beta, prefer=self._prefer, hinge=self._hinge,
                   avoid=frozenset(self._avoid), fitted_hinge=self._fitted_hinge,
                   made=frozenset(self._made))
        if isinstance(r, Skip):
            self.skip, self.choice = r, None
            if not self.history:
                self.outcome = "skipped"
            return r
        self.choice, self.skip = r, None
        self.tried.add(r.candidate.key())
        self._prefer = r.prefer
        self._full_prediction()
        self.done_segments = []
        self.history.append({"attempt": len(self.history) + 1, "params": r.params.to_json(),
                             "predicted_coverage": r.predicted_coverage, "side": r.side,
                             "predicted_turn_deg": None if r.rest_turn is None else round(
                                 float(np.degrees(r.rest_turn)), 1),
                             "planning_s": round(time.perf_counter() - t0, 3),
                             "plan_duration_s": round(r.plan.duration, 3), "notes": r.notes})
        return r

    def _full_prediction(self) -> None:
        """The chosen π's prediction with masks (the measurement's prior) and the tool, at its
        final pose, as an occluder."""
        ch, ctx = self.choice, self.ctx
        try:
            from plans.coverage import ring_tool_parts
        except ImportError:
            ring_tool_parts = None
        T_plant_tcp, T_start, path = self._press_poses()
        leaf = self._leaf().with_hinge(ch.candidate.hinge)
        kw = {}
        if ring_tool_parts is not None:
            kw["tool_parts_W"] = ring_tool_parts(T_plant_tcp)
        # the leaf resting against the held tool (plans.leaf_rest), else turned by β
        rc = rest_contact_of(ctx, leaf, ch.candidate, ch.params.placement.side, T_plant_tcp,
                             T_start, path)
        turn = ch.rest_turn = None if rc is None else rc.turn
        ch.prediction = ctx.predict(ctx.twin, self.leaf_id, motion_for(
            ctx, leaf, ch.params.beta if turn is None else turn),
            ctx.T_cam_plant(ch.params.theta), ctx.intrinsics, ch.side, **kw)
        ch.predicted_coverage = float(ch.prediction.coverage)

    def _leaf(self):
        """The twin's leaf model, with the hinge fitted to an earlier attempt (if any) as its
        last hypothesis."""
        return with_fitted_hinge(leaf_model(self.ctx.twin, self.leaf_id), self._fitted_hinge)

    def _press_poses(self):
        """The chosen plan's tool in W: (its pose at the press's end, at the stand-off on the
        way in or None, ~24 poses along the press before the end)."""
        ch, ctx = self.choice, self.ctx
        press = next(s for s in ch.plan.segments if s.name in PRESS)
        T_plant_world = np.linalg.inv(ctx.T_world_plant(ch.params.theta))
        Q = press.trajectory.positions
        path = [T_plant_world @ ctx.robot.fk(q) for q in Q[:-1][::max(1, len(Q) // 24)]]
        approach = next((s for s in ch.plan.segments if s.name == "approach"), None)
        T_start = None if approach is None else T_plant_world @ ctx.robot.fk(
            approach.trajectory.positions[0])
        return T_plant_world @ ctx.robot.fk(Q[-1]), T_start, path

    def _refit_hinge(self) -> bool:
        """After an attempt whose turn the image fitted: the hinge, along the line from the
        twin's blade base through its petiole's start (and up to ``HINGE_REACH`` beyond), at
        which the leaf would rest on the executed press at the fitted turn — planned under
        next when it explains that turn better than the hinge the attempt was planned under.

        Why: the twin's hinge (its petiole's start) lies nearer the blade than the true
        attachment (bench, 7cef336: the resting turn 14° from the true one on average, mostly
        too far; the fitted turn 6°), so a retry priced about it expects the leaf to turn
        further than it will (croton leaf 102: −47° predicted, −27° true, the tool hiding all
        of the hidden side there)."""
        ch, h = self.choice, self.history[-1] if self.history else {}
        fit = h.get("fitted_turn_deg")
        if ch is None or fit is None or ch.rest_turn is None:
            return False
        fit = np.radians(float(fit))
        leaf = self._leaf()
        n_twin = len(leaf.hinges) - (self._fitted_hinge is not None)
        base, start = np.asarray(leaf.hinges[n_twin - 1]), np.asarray(leaf.hinges[0])
        u = start - base
        if np.linalg.norm(u) < 0.005:  # no petiole: back along the blade's axis
            u = -np.asarray(leaf.axis, float) * 0.005
        reach = np.linalg.norm(u) + HINGE_REACH
        u = u / np.linalg.norm(u)
        T_tcp, T_start, path = self._press_poses()
        side = ch.params.placement.side

        def error(point) -> float:
            rc = rest_contact_of(self.ctx, replace(leaf, hinge=np.asarray(point, float)),
                                 ch.candidate, side, T_tcp, T_start, path)
            return np.inf if rc is None or rc.turn is None else abs(rc.turn - fit)

        now = abs(ch.rest_turn - fit)
        best, point = min((error(base + s * u), tuple(base + s * u))
                          for s in np.arange(0.0, reach + 1e-9, HINGE_STEP))
        if best < min(now - np.radians(3), np.radians(6)):
            self._fitted_hinge = np.asarray(point)
            self._hinge, self._slips = n_twin, 0
            h["refitted_hinge"] = {"point": [round(float(x), 4) for x in point],
                                   "turn_error_deg": [round(float(np.degrees(now)), 1),
                                                      round(float(np.degrees(best)), 1)]}
            return True
        return False

    def _require(self, *done: str) -> InspectionChoice:
        if self.choice is None:
            raise InspectionStateError(f"leaf {self.leaf_id}: no plan chosen (call choose())")
        missing = [d for d in done if d not in self.done_segments]
        if missing:
            raise InspectionStateError(f"leaf {self.leaf_id}: step needs {missing} done first")
        return self.choice

    # ---- execution -------------------------------------------------------------------------
    def align(self, call, turntable, *, arm=None, camera=None, out_dir=None) -> float:
        """Turn the plate to the chosen θ (the arm parked).  With ``camera`` the before image
        is taken there too.  Returns the encoder angle."""
        ch = self._require()
        if arm is not None:
            q = np.asarray(call(arm, "joint_positions"), float)
            if np.max(np.abs(q - self.ctx.q_park)) > PARK_TOLERANCE:
                raise InspectionStateError("the arm is not parked: the plate must not turn")
        enc = float(call(turntable, "rotate_to", float(ch.params.theta)))
        d = abs((enc - ch.params.theta + np.pi) % (2 * np.pi) - np.pi)
        if d > ANGLE_TOLERANCE:
            raise DeviceError(getattr(turntable, "name", "turntable"),
                              f"plate landed {np.degrees(d):.2f}° from the planned angle")
        self.angle = enc
        self.done_segments = ["align"]
        if camera is not None:
            frame = call(camera, "capture")
            self.before = np.asarray(frame.image)
            if out_dir is not None:
                self._write_image(Path(out_dir) / f"before-{len(self.history)}.png", self.before)
        return enc

    def _run(self, call, arm, names) -> None:
        ch = self.choice
        allowed_names = tuple(self.ctx.contact_names(self.leaf_id))
        for seg in ch.plan.segments:
            if seg.name not in names:
                continue
            allowed = allowed_names if seg.allowed_contacts else ()
            try:
                call(arm, "execute", seg.trajectory, allowed_contacts=allowed)
            except ContactDetected as e:
                self.outcome = "stopped"
                self.history[-1]["stopped"] = {"segment": seg.name, "error": str(e)[:300]}
                self._back_out(call, arm, seg)
                raise
            self.done_segments.append(seg.name)

    def _back_out(self, call, arm, seg) -> None:
        """After a contact stop: back along the way in to the park pose (segments done so far
        reversed, the interrupted one from where the arm stands)."""
        ch = self.choice
        q_now = np.asarray(call(arm, "joint_positions"), float)
        P = seg.trajectory.positions
        k = int(np.argmin(np.linalg.norm(P - q_now, axis=1)))
        notes = self.history[-1].setdefault("back_out", [])
        allowed = tuple(self.ctx.contact_names(self.leaf_id))
        try:
            if k > 0:
                path = np.vstack([q_now, P[:k + 1][::-1]])
                traj = time_path(self.ctx.robot, path, self.ctx.limits)
                call(arm, "execute", traj, allowed_contacts=allowed)
            done = [s for s in ch.plan.segments if s.name in self.done_segments]
            for s in reversed(done):
                call(arm, "execute", _reverse(s.trajectory), allowed_contacts=allowed)
            notes.append("backed out to the start pose")
        except Exception as e:  # noqa: BLE001 — report, the caller raises the contact anyway
            notes.append(f"could not back out ({type(e).__name__}: {str(e)[:200]}); the arm "
                         f"stays where it stopped: an operator must clear it")

    def position(self, call, arm) -> None:
        """Transit to the stand-off pose and slide in to just off the blade."""
        self._require("align")
        q = np.asarray(call(arm, "joint_positions"), float)
        if np.max(np.abs(q - self.choice.plan.q_start)) > PARK_TOLERANCE:
            raise InspectionStateError("the arm is not where the plan starts (parked)")
        self._run(call, arm, ("transit", "approach"))

    def manipulate(self, call, arm) -> None:
        """Lift or push, turning the tool by φ."""
        self._require("align")
        self._run(call, arm, PRESS)

    def capture(self, call, camera, out_dir=None) -> dict:
        """The inspection image with the leaf held; measured and predicted coverage."""
        ch = self._require(*[s for s in ("lift", "push") if any(
            g.name == s for g in self.choice.plan.segments)])
        frame = call(camera, "capture")
        img = np.asarray(frame.image)
        m = self.ctx.measure(img, ch.prediction, image_before=self.before, seed=self.ctx.seed)
        rec = {"measured_coverage": float(m.coverage), "predicted_coverage":
               float(ch.predicted_coverage), "measure_notes": list(m.notes),
               "fitted_turn_deg": None if getattr(m, "fitted_angle", None) is None
               else round(float(np.degrees(m.fitted_angle)), 1)}
        if out_dir is not None:
            p = self._write_image(Path(out_dir) / f"after-{len(self.history)}.png", img)
            rec["image"] = str(p)
        self.history[-1].update(rec)
        self.last_image = img
        return rec

    def retract(self, call, arm) -> None:
        """Release the leaf, retreat along the way in, park."""
        self._require("align")
        self._run(call, arm, RELEASE + ("retreat", "park"))

    def adjust(self, measured: float | dict) -> bool:
        """Pick the next π after an attempt measured ``measured``; False when the leaf is done
        (observed, or nothing left to try).  A turn the image fitted that another hinge
        explains better → replan about that hinge (:meth:`_refit_hinge`); else too little
        coverage with the leaf moving as predicted → a bigger lift next; much less than
        predicted (a slip, a neighbour in the way) → another θ/φ/placement first."""
        c = float(measured["measured_coverage"] if isinstance(measured, dict) else measured)
        if self.history:
            self.history[-1]["measured_coverage"] = c
        if c >= self.threshold:
            self.outcome = "observed"
            return False
        self.outcome = "below_threshold"
        if len(self.history) >= self.attempts or self.mode == "paper":
            return False
        ch = self.choice
        if ch is not None and ch.motion_key is not None:  # the same motion again would show
            self._made.add(ch.motion_key)  # the same: it is not planned again
        rest = getattr(ch.prediction, "rest_coverage", float("nan")) if ch else float("nan")
        if self._refit_hinge():  # the leaf turned, about another hinge: replan about it
            self._min_beta, self._prefer = 0.0, {}
        elif ch is not None and c >= ch.predicted_coverage - 0.15:
            self._min_beta = abs(ch.params.beta) + np.radians(5)  # it moved, but not enough
            r = self.choose()
            if not isinstance(r, Skip):
                return True
            # no bigger turn is allowed (the largest β was made): the same turn from another
            # ring place or plate angle, where the tool may hide less of what it shows (bench,
            # 65171bc: alocasia leaf 100 turned 55° and showed 0.71, the ring and handle over
            # the rest; anthurium leaf 101 0.52 with 0.89 in view without the tool)
            self._min_beta = abs(ch.params.beta) - 1e-6
            self._avoid.add((round(ch.params.theta, 6), ch.params.placement))
        else:  # it did not do what the twin said: avoid the same θ and placement
            self._prefer = {}
            if ch is not None:
                self._avoid.add((round(ch.params.theta, 6), ch.params.placement))
            if (ch is not None and np.isfinite(rest) and c <= rest + 0.1
                    and ch.params.manipulation.path == "arc"):
                # the leaf did not turn (slipped off the ring): a second slip says the hinge
                # guess may be wrong (the ring circled the wrong axis): the next hypothesis.
                # Why not at the first: on the eight-preset bench two leaves that slipped once
                # moved at the next θ under the same hinge, and slipped again under the next
                # hinge when the slip was read as a wrong hinge.  The placement is the
                # ring's place on the blade, whatever the plate's angle: on the bench (871bf52
                # and 9048a61) every retry that put the ring at the same place (offset, side,
                # tilt, handle heading) at another θ slipped again, 7 of 7 on four leaves;
                # with only the handle's heading changed, 2 of 6
                self._avoid.add((None, ch.params.placement))
                self._slips += 1
                if self._slips >= 2:
                    self._hinge, self._min_beta, self._slips = self._hinge + 1, 0.0, 0
        r = self.choose()
        return not isinstance(r, Skip)

    def run(self, call, turntable, arm, camera, out_dir=None) -> dict:
        """All steps for one leaf (a bench's loop; the station calls the steps itself)."""
        r = self.choice or self.choose()
        while not isinstance(r, Skip):
            self.align(call, turntable, arm=arm, camera=camera, out_dir=out_dir)
            self.position(call, arm)
            self.manipulate(call, arm)
            rec = self.capture(call, camera, out_dir)
            self.retract(call, arm)
            if not self.adjust(rec):
                break
            r = self.choice
        return self.to_json()

    # ---- files -----------------------------------------------------------------------------
    @staticmethod
    def _write_image(path: Path, img: np.ndarray) -> Path:
        import cv2

        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            raise FileExistsError(f"{path} exists: captured images are never overwritten")
        if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {path}")
        return path

    def to_json(self) -> dict:
        d = {"leaf_id": self.leaf_id, "mode": self.mode, "threshold": self.threshold,
             "attempts": self.attempts, "outcome": self.outcome, "history": self.history,
             "tried": [list(k) for k in self.tried], "done_segments": self.done_segments,
             "angle_rad": self.angle, "min_beta_rad": self._min_beta, "hinge": self._hinge,
             "slips": self._slips, "fitted_hinge": None if self._fitted_hinge is None
             else [float(x) for x in self._fitted_hinge],
             "made": [_made_to_json(k) for k in sorted(self._made, key=str)],
             "avoid": [[th, pl.to_json()] for th, pl in sorted(
                 self._avoid, key=lambda a: (a[0] is not None, a[0] or 0.0, str(a[1])))],
             "skip": None if self.skip is None else {"reason": self.skip.reason,
                                                     "details": self.skip.details}}
        if self.choice is not None:
            ch = self.choice
            d["choice"] = {"params": ch.params.to_json(), "side": ch.side,
                           "predicted_coverage": ch.predicted_coverage,
                           "candidate": list(ch.candidate.key()) + [ch.candidate.predicted],
                           "plan": plan_to_dict(ch.plan), "notes": ch.notes,
                           "motion_key": None if ch.motion_key is None
                           else _made_to_json(ch.motion_key)}
        return d

    @classmethod
    def from_json(cls, ctx: InspectionContext, d: dict) -> LeafInspection:
        """Continue a leaf from its stored state (the plan comes back as it was planned; its
        prediction is recomputed, not stored)."""
        li = cls(ctx, int(d["leaf_id"]), d["mode"], float(d["threshold"]), int(d["attempts"]))
        li.outcome, li.history = d["outcome"], list(d["history"])
        li.tried = {tuple(k) for k in d["tried"]}
        li.done_segments = list(d["done_segments"])
        li.angle, li._min_beta = d.get("angle_rad"), float(d.get("min_beta_rad", 0.0))
        li._hinge, li._slips = int(d.get("hinge", 0)), int(d.get("slips", 0))
        if d.get("fitted_hinge") is not None:
            li._fitted_hinge = np.asarray(d["fitted_hinge"], float)
        li._avoid = {(None if th is None else float(th), ToolPlacement.from_json(pl))
                     for th, pl in d.get("avoid", [])}
        li._made = {_made_from_json(k) for k in d.get("made", [])}
        if d.get("skip"):
            li.skip = Skip(li.leaf_id, d["skip"]["reason"], d["skip"].get("details", {}))
        c = d.get("choice")
        if c:
            th, kind, beta, f, path, h, pred = c["candidate"]
            cand = Candidate(float(th), kind, float(beta), float(f), path, float(pred), int(h),
                             c["side"])
            li.choice = InspectionChoice(li.leaf_id, li.mode, InspectionParams.from_json(
                c["params"]), plan_from_dict(c["plan"]), c["side"],
                float(c["predicted_coverage"]), None, list(c.get("notes", [])))
            li.choice.candidate, li.choice.prefer = cand, {}
            if c.get("motion_key") is not None:
                li.choice.motion_key = _made_from_json(c["motion_key"])
            li._full_prediction()
        return li


def _made_to_json(k: tuple) -> list:
    th, pl, kind, dist, phi, path, hinge_mm = k
    return [th, pl.to_json(), kind, dist, phi, path, list(hinge_mm)]


def _made_from_json(v: list) -> tuple:
    th, pl, kind, dist, phi, path, hinge_mm = v
    return (float(th), ToolPlacement.from_json(pl), kind, float(dist), float(phi), path,
            tuple(int(x) for x in hinge_mm))
