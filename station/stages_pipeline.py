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
    """Index what the run found by leaf id: shape, inspection views, coverage → report/."""
    twin = _load_twin(run)
    rows = []
    for c in twin.leaves():
        row = {"id": c.id, "class": c.cls, "centre_m": [round(float(x), 5) for x in c.centre]}
        if c.shape is not None:
            row.update(length_m=c.shape.length, width_m=c.shape.width, area_m2=c.shape.area,
                       height_m=c.shape.height)
        leaf_dir = Path(inspection) / str(c.id)
        cov = leaf_dir / "coverage.json"
        if cov.exists():
            row["inspection"] = json.loads(cov.read_text())
            row["images"] = sorted(str(p.relative_to(run.run_dir)) for p in leaf_dir.glob("*.png"))
        status = run.history.leaves_done.get(str(c.id), {}).get("status")
        if status:
            row["inspection_status"] = status
        rows.append(row)
    measured = sum("length_m" in r for r in rows)
    inspected = [r for r in rows if r.get("inspection_status") == "inspected"]
    covs = [r["inspection"]["coverage"] for r in inspected if "coverage" in r.get("inspection", {})]
    summary = {
        "leaves_found": len(rows),
        "leaves_measured": measured,
        "leaves_inspected": len(inspected),
        "coverage_mean": (sum(covs) / len(covs)) if covs else None,
        "twin": str(Path(twin_dir) / "twin.json"),
        "report": str(Path(report) / "summary.json"),
    }
    with staged_output(run, report, "annotating") as tmp:
        if tmp is not None:
            fsync_write(tmp / "leaves.json", json.dumps(rows, indent=1).encode())
            fsync_write(tmp / "summary.json", json.dumps(summary, indent=1).encode())
    return json.loads((Path(report) / "summary.json").read_text())
