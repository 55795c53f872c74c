"""The work done in each state of the machine, one function per step.

A step does one unit of work and returns the trigger that moves the machine on.  Steps
recompute what is left from the run directory (the scan index, the journal), so a stage
entered again after a fault, a pause or a kill -9 continues where the last one stopped and
never captures a finished view again.  Pipeline stages built by other issues are attached in
:mod:`station.stages_pipeline`; a stage not built yet raises :class:`StageNotBuilt`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from station import stages_inspect
from station import stages_pipeline as pipeline
from station.scan import capture_stop, captured, pending_stops, read_index, stop_angle

CALIBRATION_VIEWS = "calibration-pass"  # the views; calibration/ holds the solution
SCAN_VIEWS = "scan"


# ---- turn and capture: the calibration pass and the scan --------------------------------


def _pass_dir(run, stage: str) -> Path:
    return run.run_dir / (CALIBRATION_VIEWS if stage == "calibrating" else SCAN_VIEWS)


def rotate(run, stage: str) -> str:
    """Turn the scan plate to the next stop with an eye still missing."""
    d = _pass_dir(run, stage)
    stops = run.recipe["scan"]["stops"]
    todo = pending_stops(d, stops, run.eyes)
    if not todo:
        run.record_views(stage, d)
        if stage == "calibrating":
            return "all_captured"
        run.stage_done(stage, views=len(read_index(d)))
        return "finished"
    if not (d / "cameras.json").exists():
        d.mkdir(parents=True, exist_ok=True)
        pipeline.keep_camera_model(run, d, stage)
    k = todo[0]
    angle = stop_angle(k, stops)
    tt = run.devices.scan_turntable
    encoder = run.bus.call(tt, "rotate_to", angle, meta={"stop": k},
                           timeout=run.bus.timeout(run.recipe["scan"]["command_timeout_s"]))
    run.current_stop = (stage, k, angle, float(encoder))
    run.progress(stage, stop=k, stops=stops)
    return "rotated"


def capture(run, stage: str) -> str:
    """Capture every selected eye at the stop the plate is at; each view written at once."""
    cur = run.current_stop
    if cur is None or cur[0] != stage:
        return "captured"  # no stop in hand (entered fresh): the next rotate finds it
    _, k, angle, encoder = cur
    d = _pass_dir(run, stage)
    t = run.recipe["scan"]["command_timeout_s"]
    capture_stop(run.devices.stereo_cameras, d, k, angle, encoder, eyes=run.eyes,
                 capture=lambda cam: run.bus.call(cam, "capture", meta={"stop": k},
                                                  timeout=run.bus.timeout(t)),
                 on_saved=lambda v: run.artifact(d / v.file, stage, stop=v.stop, eye=v.eye))
    run.current_stop = None
    return "captured"


def solve_calibration(run) -> str:
    out = run.run_dir / "calibration"
    pipeline.calibrate(run, run.run_dir / CALIBRATION_VIEWS, out)
    run.stage_done("calibrating")
    return "finished"


# ---- the pipeline -------------------------------------------------------------------------


def reconstruct(run) -> str:
    pipeline.reconstruct(run, run.run_dir / SCAN_VIEWS, run.run_dir / "calibration",
                         run.run_dir / "capture", run.run_dir / "splats")
    run.stage_done("reconstructing")
    return "finished"


def model(run) -> str:
    pipeline.model(run, run.run_dir / "splats", run.run_dir / "twin")
    run.stage_done("modeling")
    return "finished"


# ---- annotating ---------------------------------------------------------------------------


def annotate(run) -> str:
    report = pipeline.annotate(run, run.run_dir / "twin", run.run_dir / "inspection",
                               run.run_dir / "report")
    run.summary.update(report)
    run.stage_done("annotating", **{k: v for k, v in report.items() if np.isscalar(v)})
    return "finished"


STEPS = {
    "calibrating.rotating": lambda run: rotate(run, "calibrating"),
    "calibrating.capturing": lambda run: capture(run, "calibrating"),
    "calibrating.solving": solve_calibration,
    "scanning.rotating": lambda run: rotate(run, "scanning"),
    "scanning.capturing": lambda run: capture(run, "scanning"),
    "reconstructing": reconstruct,
    "modeling": model,
    **stages_inspect.STEPS,
    "annotating": annotate,
}


def views_on_disk(run_dir: Path) -> dict:
    """(pass, stop, eye) → sha256 of every captured view (what a resume must never redo)."""
    out = {}
    for name in (CALIBRATION_VIEWS, SCAN_VIEWS):
        for (k, e), v in captured(Path(run_dir) / name).items():
            out[(name, k, e)] = v.sha256
    return out
