"""The steps of registering and of the per-leaf inspection loop.

registering: the operator carries the pot to the inspection plate (``transferring``), the
inspection camera is placed in the robot base (``hand_eye``: the station file's calibration,
or calibrated now), the plant is located on the plate (``locating``).  inspecting: each leaf
the recipe selects goes selecting → aligning → positioning → manipulating → capturing →
verifying → retracting, calling :class:`plans.inspection_loop.LeafInspection`'s steps with the
run's journaled device bus.

Every leaf's state is on disk (:mod:`station.leaf_files`): a resumed run takes a leaf up where
its files say — a finished leaf (journal ``leaf_done``) never again, a committed attempt never
captured again, an attempt cut short taken again whole.
"""

from __future__ import annotations

from drivers.interfaces import ContactDetected
from station import leaf_files
from station import stages_pipeline as pipeline
from station.journal import sha256_file

OPERATOR_TIMEOUT_S = 600.0


class StepError(RuntimeError):
    """A step cannot go on for a reason that is not a device's (bad input, missing file)."""


# ---- registering ------------------------------------------------------------------------------


def place_plant(run, site: str) -> None:
    """Have the operator put the pot on ``site``'s plate (once per session; it stays put when
    it stands there already — a real operator after a crash, a restarted simulator both)."""
    if run.plant_site == site:
        return
    op = run.devices.operator
    if op is None:
        raise StepError("the station file has no operator (`operator:`): nobody can carry the "
                        f"pot to the {site} turntable")
    run.bus.call(op, "place_plant", site, timeout=run.bus.timeout(OPERATOR_TIMEOUT_S))
    run.plant_site = site


def transfer(run) -> str:
    place_plant(run, "inspection")
    return "transferred"


def hand_eye(run) -> str:
    pipeline.hand_eye(run, run.run_dir / "hand-eye")
    return "calibrated"


def locate(run) -> str:
    pipeline.register(run, run.run_dir / "hand-eye" / "hand_eye.json",
                      run.run_dir / "registration")
    run.stage_done("registering")
    return "finished"


# ---- the leaf loop ----------------------------------------------------------------------------


def _context(run):
    """The session's InspectionContext; a twin no plan can be made from (PlanningError: no pot,
    a stem without a centre line …) is kept as the reason every leaf is skipped."""
    from plans.errors import PlanningError

    if run.inspection_ctx is None:
        try:
            run.inspection_ctx = pipeline.inspection_context(run)
        except PlanningError as e:
            run.inspection_ctx = e
            run.journal.append("note", text=f"no leaf can be planned from this twin: "
                                            f"{type(e).__name__}: {e}")
    return run.inspection_ctx


def _skip(run, reason: str) -> str:
    run.leaf_status, run.leaf_reason = "skipped", reason
    return "concluded"


def _is_skip(choice) -> bool:
    return type(choice).__name__ == "Skip" and hasattr(choice, "reason")


def select_leaf(run) -> str:
    """The next leaf the recipe asks for that is not finished; taken up where its files say."""
    leaves = pipeline.leaves_to_inspect(run)
    todo = [leaf for leaf in leaves if str(leaf) not in run.history.leaves_done]
    if not todo:
        run.stage_done("inspecting", leaves=len(leaves))
        return "finished"
    place_plant(run, "inspection")
    leaf = todo[0]
    run.leaf, run.leaf_status, run.leaf_reason, run.inspection = leaf, None, None, None
    run.bus.leaf = leaf
    run.progress("inspecting", leaf=leaf, leaves=len(leaves), done=len(leaves) - len(todo))
    from plans.errors import PlanningError

    ctx = _context(run)
    if isinstance(ctx, Exception):
        return _skip(run, f"no plan can be made from the twin ({type(ctx).__name__}: {ctx})")
    plan = leaf_files.read_plan(run.run_dir, leaf)
    if plan is None:
        insp = pipeline.leaf_inspection(run, ctx, leaf)
        try:
            choice = insp.choose()
        except PlanningError as e:  # planning of this leaf failed: report it, do not guess
            return _skip(run, f"planning failed ({type(e).__name__}: {e})")
        if _is_skip(choice):
            return _skip(run, str(choice.reason))
        run.inspection, run.leaf_attempt = insp, 1
        run.artifact(leaf_files.write_plan(run.run_dir, leaf, insp, 1), "inspecting", leaf=leaf)
        return "selected"
    try:
        insp = run.inspection = pipeline.leaf_inspection(run, ctx, leaf, plan["inspection"])
    except (ValueError, KeyError, TypeError) as e:
        # the stored loop state does not load: plan the leaf afresh rather than stop the run
        # (its committed attempts stay as they are; the next one is numbered after them)
        run.journal.append("note", text=f"leaf {leaf}: its plan.json loop state could not be "
                                        f"read back ({type(e).__name__}: {e}); planning afresh")
        if run.bus.tool_not_parked():
            raise StepError(f"leaf {leaf}: the arm is not parked and the leaf's plan cannot be "
                            f"read back to retract along it; an operator must clear it") from e
        insp = pipeline.leaf_inspection(run, ctx, leaf)
        try:
            choice = insp.choose()
        except PlanningError as e2:
            return _skip(run, f"planning failed ({type(e2).__name__}: {e2})")
        if _is_skip(choice):
            return _skip(run, str(choice.reason))
        run.inspection = insp
    if run.bus.tool_not_parked():  # left at the leaf by a crash: let go of it first
        insp.retract(run.bus.call, run.devices.arm)
    done = len(leaf_files.attempts(run.run_dir, leaf))
    run.journal.append("note", text=f"leaf {leaf} taken up again: {done} attempt(s) on disk, "
                                    f"plan for attempt {plan['attempt']}")
    if done:  # a kill between an attempt's commit and its journal records: record it now
        leaf_files.write_coverage(run.run_dir, leaf, run.recipe["coverage_threshold"])
        _journal_leaf_files(run, leaf, recovered=True)
    if plan["attempt"] > done:
        run.leaf_attempt = int(plan["attempt"])
        return "selected"
    run.leaf_attempt = done  # its last capture is on disk but was not verified: verify it
    return "recheck"


def align(run) -> str:
    """Turn the plate to θ (the arm parked) and take the before image into a fresh folder for
    this attempt (one cut short by a kill is dropped: it was never committed)."""
    tmp = leaf_files.attempt_scratch(run.run_dir, run.leaf, run.leaf_attempt)
    d = run.devices
    run.inspection.align(run.bus.call, d.inspection_turntable, arm=d.arm,
                         camera=d.inspection_camera, out_dir=tmp)
    return "aligned"


def _moving(run, step: str) -> str:
    """Position or manipulate; unexpected contact ends the leaf (the arm retracts)."""
    try:
        getattr(run.inspection, step)(run.bus.call, run.devices.arm)
    except ContactDetected as e:
        run.leaf_status, run.leaf_reason = "contact", f"{step}: {e}"
        run.journal.append("contact", leaf=str(run.leaf), step=step, message=str(e),
                           contacts=[c.__dict__ for c in e.contacts])
        return "abandon"
    return {"position": "positioned", "manipulate": "manipulated"}[step]


def position(run) -> str:
    return _moving(run, "position")


def manipulate(run) -> str:
    return _moving(run, "manipulate")


def capture(run) -> str:
    """Attempt k's images and coverage, committed whole into inspection/<leaf>/attempt-k/."""
    leaf, k = run.leaf, run.leaf_attempt
    tmp = leaf_files.leaf_dir(run.run_dir, leaf) / f"attempt-{k}.partial"
    if not tmp.is_dir():
        raise StepError(f"leaf {leaf}, attempt {k}: no {tmp.name}/ from aligning")
    insp = run.inspection
    rec = dict(insp.capture(run.bus.call, run.devices.inspection_camera, tmp))
    images = {p.stem.split("-")[0]: p.name for p in sorted(tmp.glob("*.png"))}
    choice = getattr(insp, "choice", None)
    result = {"predicted": rec.pop("predicted_coverage"), "achieved": rec.pop("measured_coverage"),
              "images": images, **{k2: v for k2, v in rec.items() if k2 != "image"}}
    if choice is not None:
        result.update(params=choice.params.to_json(), side=choice.side)
    leaf_files.commit_attempt(run.run_dir, leaf, k, tmp, result,
                              threshold=run.recipe["coverage_threshold"])
    _journal_leaf_files(run, leaf)
    return "captured"


def _journal_leaf_files(run, leaf, **info) -> None:
    """Journal the leaf's committed files the journal does not name yet (with their hash)."""
    for p in leaf_files.files_of(run.run_dir, leaf):
        if run.history.artifacts.get(str(p.relative_to(run.run_dir))) != sha256_file(p):
            run.artifact(p, "inspecting", leaf=leaf, **info)


def verify(run) -> str:
    """Enough of the hidden side seen?  Else, while attempts are left, go again (the next π is
    chosen after retracting: the loop plans it from the park pose)."""
    threshold = run.recipe["coverage_threshold"]
    cov = leaf_files.read_coverage(run.run_dir, run.leaf, threshold)
    if "coverage" not in cov:
        raise StepError(f"{leaf_files.leaf_dir(run.run_dir, run.leaf)}: the capture of leaf "
                        f"{run.leaf} left no committed attempt to verify")
    coverage = float(cov["coverage"])
    attempts = run.recipe["retries"]["leaf_attempts"]
    run.journal.append("leaf_check", leaf=str(run.leaf), attempt=run.leaf_attempt,
                       coverage=coverage, threshold=threshold)
    if coverage >= threshold:
        run.leaf_status = "inspected"
        return "verified"
    if run.leaf_attempt >= attempts:
        run.leaf_status, run.leaf_reason = "short", f"coverage {coverage:.2f} < {threshold:.2f} " \
                                                    f"after {run.leaf_attempt} attempt(s)"
        return "verified"
    run.leaf_status = "reattempt"
    return "reattempt"


def _next_attempt(run) -> bool:
    """Adjust π after a short attempt (arm parked); True when there is one to try."""
    cov = leaf_files.read_coverage(run.run_dir, run.leaf)
    coverage = float(cov.get("coverage", 0.0))
    if run.inspection is None or not run.inspection.adjust(coverage):
        run.leaf_status = "short"
        run.leaf_reason = f"coverage {coverage:.2f} < {run.recipe['coverage_threshold']:.2f} " \
                          f"after {run.leaf_attempt} attempt(s); no other π to try"
        return False
    run.leaf_attempt += 1
    run.artifact(leaf_files.write_plan(run.run_dir, run.leaf, run.inspection, run.leaf_attempt),
                 "inspecting", leaf=run.leaf)
    return True


def retract(run) -> str:
    """Let go of the leaf and park; then align again for the next π, or record the leaf."""
    if run.leaf_status == "contact" and run.bus.tool_not_parked():
        # the loop backs out along its way in after a contact stop; when even that failed the
        # arm stands somewhere no plan starts from: nothing moves it blindly
        raise StepError(f"leaf {run.leaf}: after the unexpected contact the arm could not back "
                        f"out to park ({run.bus.tool_not_parked()}); an operator must clear it, "
                        f"then `botanybot resume`")
    if run.inspection is not None and run.bus.tool_not_parked():
        run.inspection.retract(run.bus.call, run.devices.arm)
    reason = run.bus.tool_not_parked()
    if reason:
        raise StepError(f"leaf {run.leaf}: the arm did not get back to park ({reason})")
    if run.leaf_status == "reattempt":
        if _next_attempt(run):
            run.leaf_status = None
            return "realign"
    if run.leaf is not None:
        status = run.leaf_status or "skipped"
        reason = run.leaf_reason or ("skipped by the operator" if status == "skipped" else None)
        cov = leaf_files.read_coverage(run.run_dir, run.leaf)
        run.leaf_finished(run.leaf, status=status, reason=reason,
                          attempts=len(cov.get("attempts", [])), coverage=cov.get("coverage"),
                          predicted=cov.get("predicted"))
    run.leaf, run.leaf_status, run.leaf_reason, run.inspection = None, None, None, None
    run.bus.leaf = None
    return "retracted"


STEPS = {
    "registering.transferring": transfer,
    "registering.hand_eye": hand_eye,
    "registering.locating": locate,
    "inspecting.selecting": select_leaf,
    "inspecting.aligning": align,
    "inspecting.positioning": position,
    "inspecting.manipulating": manipulate,
    "inspecting.capturing": capture,
    "inspecting.verifying": verify,
    "inspecting.retracting": retract,
}
