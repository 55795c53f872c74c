"""Where the run attaches the pipeline stages other issues build (calibration, splats, twin).

Each stage writes into a fresh folder beside its output and renames it into place when it
has finished, so a stage killed half way leaves nothing that looks done; a folder already in
place was finished (the rename is atomic) and is adopted, never recomputed.  A stage whose
code is not in the tree yet raises :class:`StageNotBuilt`, which sends the machine to fault.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
from contextlib import contextmanager
from pathlib import Path

from drivers.atomic_files import fsync_write


class StageNotBuilt(RuntimeError):
    """The code a stage needs is not in the tree yet."""

    def __init__(self, stage: str, issue: int, what: str):
        super().__init__(f"stage {stage} is not built yet (issue {issue}): {what}")
        self.stage, self.issue = stage, issue


def attach(module: str, name: str, stage: str, issue: int):
    """``module.name``, or :class:`StageNotBuilt` naming what is missing."""
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name and module.startswith(e.name):
            raise StageNotBuilt(stage, issue, f"no module {module}") from None
        raise
    fn = getattr(mod, name, None)
    if fn is None:
        raise StageNotBuilt(stage, issue, f"{module} has no {name}()")
    return fn


@contextmanager
def staged_output(run, final: Path, stage: str):
    """Yield a scratch folder for ``final``; on success rename it into place and journal it.

    Yields None when ``final`` is already in place (finished before a kill): nothing to do.
    """
    final = Path(final)
    if final.exists():
        run.journal.append("note", text=f"{final.name}/ was finished before; adopted")
        _journal_tree(run, final, stage)
        yield None
        return
    tmp = final.with_name(final.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)  # a stage killed half way: computed, not captured; redo it
    tmp.mkdir(parents=True)
    yield tmp
    os.replace(tmp, final)
    _fsync_dir(final.parent)
    _journal_tree(run, final, stage)


def _fsync_dir(d: Path) -> None:
    fd = os.open(d, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _journal_tree(run, root: Path, stage: str) -> None:
    known = run.history.artifacts
    for p in sorted(root.rglob("*")):
        if p.is_file():
            rel = str(p.relative_to(run.run_dir))
            if rel not in known:
                run.artifact(p, stage)


# ---- the stages ---------------------------------------------------------------------------


def keep_camera_model(run, views_dir: Path, stage: str) -> None:
    """Write the scan cameras' model (intrinsics, factory extrinsics) beside a pass's views,
    before its first view: calibration reads it from there."""
    model_of = attach("reconstruction.capture", "camera_model_from_devices", stage, 3)
    write = attach("reconstruction.capture", "write_camera_model", stage, 3)
    path = write(views_dir, model_of(run.devices.stereo_cameras))  # refuses a different one
    rel = str(Path(path).relative_to(run.run_dir))
    if rel not in run.history.artifacts:
        run.artifact(Path(path), stage)


def calibrate(run, views_dir: Path, out: Path) -> None:
    """The calibration pass's views → calibration/calibration.json (issue 3)."""
    fn = attach("reconstruction.capture", "calibrate_scan_dir", "calibrating.solving", 3)
    with staged_output(run, out, "calibrating") as tmp:
        if tmp is not None:
            fn(views_dir, tmp, min_views_per_eye=run.recipe["calibration"]["min_views_per_eye"])


def reconstruct(run, scan_dir: Path, calibration: Path, capture: Path, splats: Path) -> None:
    """The scan + the calibration → capture/ (posed, masked; issue 3) → splats/ (issue 4)."""
    make_dataset = attach("reconstruction.capture", "dataset_from_scan", "reconstructing", 3)
    train = attach("reconstruction.splats.train", "reconstruct", "reconstructing", 4)
    with staged_output(run, capture, "reconstructing") as tmp:
        if tmp is not None:
            make_dataset(scan_dir, calibration, tmp, masking=run.recipe["masking"]["method"])
    r = run.recipe["reconstruction"]
    config = {k: r[k] for k in ("iterations", "downscale", "alpha_weight", "sh_degree",
                                 "init_gaussians", "backend") if k in r}
    config["seed"] = run.recipe["seed"]  # the rest: the trainer's defaults (in metrics.json)
    with staged_output(run, splats, "reconstructing") as tmp:
        if tmp is not None:
            train(capture, tmp, config, progress=False)


def model(run, splats: Path, twin: Path) -> None:
    analyze = attach("reconstruction.twin", "analyze", "modeling", 5)
    ply = Path(splats) / "splats.ply"
    if not ply.exists():
        raise FileNotFoundError(f"{ply}: the reconstruction left no splats.ply")
    seg = run.recipe["segmentation"]
    with staged_output(run, twin, "modeling") as tmp:
        if tmp is not None:
            analyze(ply, tmp, detector=seg["detector"], measure=seg["measure"])


def _load_twin(run):
    load = attach("reconstruction.twin", "load_twin", "modeling", 5)
    return load(run.run_dir / "twin" / "twin.json")


def leaves_to_inspect(run) -> list[int]:
    """The twin's leaves the recipe selects (all, by id, none; longer than a minimum)."""
    sel = run.recipe["leaves"]
    if sel["select"] == "none":
        return []
    twin = _load_twin(run)
    leaves = twin.leaves()
    ids = {c.id for c in leaves}
    if sel["select"] == "ids":
        missing = [i for i in sel["ids"] if i not in ids]
        if missing:
            raise ValueError(f"recipe leaves.ids asks for leaf {missing[0]}, which the twin does "
                             f"not have (its leaves: {sorted(ids)})")
        leaves = [c for c in leaves if c.id in set(sel["ids"])]
    min_len = sel["min_length_m"]
    return [c.id for c in leaves if c.shape is None or c.shape.length >= min_len]


def annotate(run, twin_dir: Path, inspection: Path, report: Path) -> dict:
    """Index what the run found by leaf id → report/: the annotated twin (twin.json with each
    leaf's inspection: images, predicted and achieved coverage, π, outcome) and its schema,
    a flat table (leaves.json), the summary and a page for the operator (index.html)."""
    from station import report_page
    from station.annotated_twin import annotate_twin, schema

    twin = _load_twin(run)
    done = run.history.leaves_done
    annotated = annotate_twin(run.run_dir, Path(twin_dir) / "twin.json", done,
                              run.recipe["coverage_threshold"])
    by_id = {c["id"]: c for c in annotated["components"]}
    rows = []
    for c in twin.leaves():
        row = {"id": c.id, "class": c.cls, "centre_m": [round(float(x), 5) for x in c.centre]}
        if c.shape is not None:
            row.update(length_m=c.shape.length, width_m=c.shape.width, area_m2=c.shape.area,
                       height_m=c.shape.height)
        insp = by_id[c.id]["inspection"]
        row.update(outcome=insp["outcome"], reason=insp["reason"],
                   predicted_coverage=insp["predicted_coverage"],
                   achieved_coverage=insp["achieved_coverage"], attempts=len(insp["attempts"]),
                   images=[p for a in insp["attempts"] for p in a["images"].values()])
        rows.append(row)
    measured = sum("length_m" in r for r in rows)
    inspected = [r for r in rows if r["outcome"] == "inspected"]
    tried = [r for r in rows if r["achieved_coverage"] is not None]

    def mean(key, rs):
        v = [r[key] for r in rs if r[key] is not None]
        return (sum(v) / len(v)) if v else None

    summary = {
        "leaves_found": len(rows),
        "leaves_measured": measured,
        "leaves_inspected": len(inspected),
        "leaves_short": sum(r["outcome"] == "short" for r in rows),
        "leaves_skipped": sum(r["outcome"] == "skipped" for r in rows),
        "leaves_contact": sum(r["outcome"] == "contact" for r in rows),
        "coverage_mean": mean("achieved_coverage", tried),
        "predicted_coverage_mean": mean("predicted_coverage", tried),
        "twin": str(Path(twin_dir) / "twin.json"),
        "annotated_twin": str(Path(report) / "annotated_twin.json"),
        "report": str(Path(report) / "summary.json"),
        "page": str(Path(report) / "index.html"),
    }
    with staged_output(run, report, "annotating") as tmp:
        if tmp is not None:
            fsync_write(tmp / "annotated_twin.json", json.dumps(annotated, indent=1).encode())
            fsync_write(tmp / "annotated_twin.schema.json", json.dumps(schema(), indent=1)
                        .encode())
            fsync_write(tmp / "leaves.json", json.dumps(rows, indent=1).encode())
            fsync_write(tmp / "summary.json", json.dumps(summary, indent=1).encode())
            fsync_write(tmp / "index.html",
                        report_page.render(annotated, summary, run.run_dir.name).encode())
    return json.loads((Path(report) / "summary.json").read_text())


# ---- registering and inspecting (issue 7) -----------------------------------------------------

STATION_HAND_EYE = "station-hand-eye.json"  # the station file's hand-eye, copied at create_run


def station_cfg(run) -> dict:
    from station.station_file import load_station_file

    return load_station_file(run.station_file).data


def hand_eye(run, out: Path) -> None:
    """hand-eye/hand_eye.json: T_base_cam, from the station file or calibrated now (which one
    goes into the journal and the file's ``source``)."""
    with staged_output(run, out, "registering") as tmp:
        if tmp is None:
            return
        given = run.run_dir / STATION_HAND_EYE
        if given.exists():
            read = attach("plans.hand_eye", "read_T_base_cam", "registering.hand_eye", 7)
            read(given)  # refuses a file that is not a rigid transform
            doc = json.loads(given.read_text())
            doc["source"] = "station file (inspection.camera.hand_eye)"
            run.journal.append("note", text="hand-eye: T_base_cam from the station file "
                                            "(inspection.camera.hand_eye); not calibrated in "
                                            "this run")
            fsync_write(tmp / "hand_eye.json", (json.dumps(doc, indent=2) + "\n").encode())
            return
        from station.hand_eye_setup import calibrate_hand_eye, write_result

        run.journal.append("note", text="hand-eye: the station file names no "
                                        "inspection.camera.hand_eye; calibrating it in this run")
        he = calibrate_hand_eye(run.devices, station_cfg(run), call=run.bus.call,
                                seed=run.recipe["seed"],
                                note=lambda t: run.journal.append("note", text=t))
        write_result(he, tmp / "hand_eye.json", source="calibrated in this run",
                     station=str(run.station_file or "config/station.sim.yaml"))


def register(run, hand_eye_file: Path, out: Path) -> None:
    """registration/: the plant on the inspection plate, in the robot base (issue 7 part 1);
    the inspection camera's registration views are kept beside it."""
    import cv2

    read = attach("plans.hand_eye", "read_T_base_cam", "registering.locating", 7)
    reg_at = attach("reconstruction.registration", "register_at_inspection",
                    "registering.locating", 7)
    d = run.devices
    tt, cam = d.inspection_turntable, d.inspection_camera
    t = run.recipe["scan"]["command_timeout_s"]
    with staged_output(run, out, "registering") as tmp:
        if tmp is None:
            return
        T_base_cam = read(hand_eye_file)
        views: list = []

        def capture():
            f = run.bus.call(cam, "capture", timeout=run.bus.timeout(t))
            ok, png = cv2.imencode(".png", cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
            if ok:
                fsync_write(tmp / f"view-{len(views):02d}.png", png.tobytes())
            views.append(f)
            return f

        reg = reg_at(tt, cam, T_base_cam=T_base_cam, capture=capture,
                     rotate=lambda a: run.bus.call(tt, "rotate_to", a,
                                                   timeout=run.bus.timeout(t)))
        fsync_write(tmp / "registration.json",
                    (json.dumps(reg.summary(), indent=2) + "\n").encode())


def tool_touches_leaves(cfg: dict) -> tuple[str, ...]:
    """The contacts the arm may make while it lifts or pushes: the tool's links on any leaf
    (``link:leaf-*`` patterns).  The arm cannot tell one leaf from another — a real one senses
    force, not names — so anything else touched, or any other link touching, stops it."""
    from drivers.config_files import config_path
    from drivers.ring_tool import load_ring_tool_config

    geometry = cfg["inspection"]["tool"].get("geometry", "robots/ring_tool.yaml")
    links = load_ring_tool_config(config_path(geometry)).get("links", ["ring_tool"])
    return tuple(f"{link}:leaf-*" for link in links)


def policy_settings(recipe: dict):
    """The inspection policy's settings the recipe sets (the rest: the policy's defaults)."""
    cls = attach("plans.inspection_policy", "PolicySettings", "inspecting.selecting", 7)
    return cls(max_beta_deg=float(recipe["max_leaf_turn_deg"]))


def inspection_context(run):
    """What every leaf's inspection plans with (plans.inspection_policy.InspectionContext):
    the twin, the registration, the hand-eye, the camera model, the site, the robot, the arm's
    limits at the recipe's speed, the park pose."""
    from drivers.interfaces import JointLimits
    from plans.robot_model import RobotModel
    from plans.site import load_inspection_site
    from station.registration_file import read_registration

    ctx_cls = attach("plans.inspection_loop", "InspectionContext", "inspecting.selecting", 7)
    read = attach("plans.hand_eye", "read_T_base_cam", "inspecting.selecting", 7)
    reg = read_registration(run.run_dir / "registration" / "registration.json")
    d = run.devices
    cfg = station_cfg(run)
    site = load_inspection_site(cfg)
    allowed = tool_touches_leaves(cfg)
    lim = d.arm.limits
    limits = JointLimits(lim.lower, lim.upper, lim.velocity * run.recipe["speed_scale"],
                         lim.acceleration)
    return ctx_cls(twin=_load_twin(run), registration=reg,
                   T_base_cam=read(run.run_dir / "hand-eye" / "hand_eye.json"),
                   intrinsics=d.inspection_camera.intrinsics, site=site,
                   robot=RobotModel(T_world_base=site.T_world_base), limits=limits,
                   q_park=run.bus.park_q, seed=run.recipe["seed"],
                   settings=policy_settings(run.recipe),
                   contact_names=lambda leaf_id: allowed)


def leaf_inspection(run, ctx, leaf: int, plan: dict | None = None):
    """The leaf's ``LeafInspection`` (plans/inspection_loop.py): new, or continued from the
    state an earlier session stored in ``plan.json``."""
    cls = attach("plans.inspection_loop", "LeafInspection", "inspecting.selecting", 7)
    if plan is not None:
        return cls.from_json(ctx, plan)
    r = run.recipe
    return cls(ctx, leaf, r["primitive"], r["coverage_threshold"], r["retries"]["leaf_attempts"])
