"""Station bench: wall time of whole runs (ci, default) and kill -9 / resume trials.

Each run is a real `botanybot run` subprocess on the simulated station.  The kill trials
SIGKILL a ci run at random moments (a random number of journal records after the session
started), resume it until it completes, and compare it with an uninterrupted run of the same
recipe and seed: views captured again, views rewritten, stages, and the twin.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sim.bench import format_table, write_json
from sim.bench.kill_harness import PASSES, finished_views, journal_lines, kill_and_resume
from station.journal import read_records, replay


def _cli(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "station.cli", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def timed_run(recipe: str, out: Path, station: Path | None) -> dict:
    args = ["run", recipe, "--out", out, "--quiet"] + (["--station", station] if station else [])
    t0 = time.perf_counter()
    p = _cli(*args)
    log, _ = p.communicate()
    wall = time.perf_counter() - t0
    h = replay(out) if (out / "journal.jsonl").exists() else None
    stages = {r["stage"]: r["s"] for r in read_records(out / "journal.jsonl")
              if r["kind"] == "stage_done"} if h else {}
    summary = {}
    if (out / "report" / "summary.json").exists():
        summary = json.loads((out / "report" / "summary.json").read_text())
    fault = next((r for r in reversed(read_records(out / "journal.jsonl"))
                  if r["kind"] == "fault"), None) if h else None
    return {"recipe": recipe, "rc": p.returncode, "wall_s": round(wall, 1),
            "outcome": h.outcome if h else None, "stages_s": stages,
            "leaves_found": summary.get("leaves_found"),
            "leaves_measured": summary.get("leaves_measured"),
            "leaves_inspected": summary.get("leaves_inspected"),
            "leaves_short": summary.get("leaves_short"),
            "leaves_skipped": summary.get("leaves_skipped"),
            "leaves_contact": summary.get("leaves_contact"),
            "coverage_mean": summary.get("coverage_mean"),
            "predicted_coverage_mean": summary.get("predicted_coverage_mean"),
            "fault": fault["message"] if fault and (h and h.outcome != "done") else None,
            "log_tail": log.decode(errors="replace")[-400:] if p.returncode else ""}


def _twin_leaves(run_dir: Path) -> list:
    doc = json.loads((run_dir / "twin" / "twin.json").read_text())
    return [(c["id"], c["class"], (c.get("shape") or {}).get("length"))
            for c in doc["components"]]


def kill_trials(recipe: str, ref: Path, work: Path, kills: int, seed: int,
                station: Path | None) -> dict:
    run_dir = work / "killed"
    args = ["run", recipe, "--out", run_dir, "--quiet"] + (["--station", station] if station
                                                            else [])
    t0 = time.perf_counter()
    kt = kill_and_resume(_cli, args, run_dir, kills=kills, total_records=journal_lines(ref),
                        rng=random.Random(seed),
                        snapshot=lambda d: (finished_views(d), journal_lines(d),
                                            set(replay(d).leaves_done)))
    trials, killed, moments = kt.snapshots, kt.killed, kt.kill_at_records
    if not (run_dir / "journal.jsonl").exists() or replay(run_dir).outcome not in ("done",
                                                                                   "fault"):
        _cli("resume", run_dir, "--quiet").communicate()
    wall = time.perf_counter() - t0
    h = replay(run_dir)
    final = finished_views(run_dir)
    eyes = {e for (_, _, e) in final}
    records = read_records(run_dir / "journal.jsonl")
    recaptured = rewritten = leaves_touched = 0
    for before, seq, leaves_done in trials:
        leaves_touched += sum(1 for r in records[seq:] if r["kind"] == "command"
                              and r.get("leaf") in leaves_done)
        rewritten += sum(final.get(k) != v for k, v in before.items())
        full = {(p, s) for (p, s, _) in before if all((p, s, e) in before for e in eyes)}
        recaptured += sum(1 for r in records[seq:] if r["kind"] == "command"
                          and r["command"] == "capture" and r["state"].split(".")[0] in PASSES
                          and (PASSES[r["state"].split(".")[0]], r["stop"]) in full)
    same_views = set(final) == set(finished_views(ref))
    twin_same = None
    if h.outcome == "done" and (ref / "twin" / "twin.json").exists():
        twin_same = _twin_leaves(run_dir) == _twin_leaves(ref)
    fault = next((r["message"] for r in reversed(records) if r["kind"] == "fault"), None)
    return {"kills": killed, "kill_at_records": moments, "sessions": h.sessions,
            "fault": fault if h.outcome != "done" else None,
            "completed": h.outcome == "done", "wall_s": round(wall, 1),
            "finished_views_recaptured": recaptured, "finished_views_rewritten": rewritten,
            "finished_leaves_commanded_again": leaves_touched,
            "same_views_as_uninterrupted": same_views, "twin_equal_to_uninterrupted": twin_same,
            "stages_same": h.stages_done == replay(ref).stages_done}


def run(recipes: list[str], kills: int, seed: int, json_path, station: Path | None,
        work: Path | None) -> int:
    work = Path(work or tempfile.mkdtemp(prefix="bench-station-"))
    work.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    figures: dict = {"runs": {}}
    rows = []
    for r in recipes:
        res = timed_run(r, work / f"{r}-{stamp}", station)
        figures["runs"][r] = res
        cov = res["coverage_mean"]
        rows.append((f"run {r}", f"{res['outcome']} in {res['wall_s']} s; leaves found "
                                 f"{res['leaves_found']}, measured {res['leaves_measured']}, "
                                 f"inspected {res['leaves_inspected']} (short "
                                 f"{res['leaves_short']}, skipped {res['leaves_skipped']}, "
                                 f"contact {res['leaves_contact']}), coverage "
                                 f"{'—' if cov is None else f'{cov:.2f}'}"
                     + (f"; fault: {res['fault']}" if res["fault"] else "")))
        for stage, s in res["stages_s"].items():
            rows.append((f"  {stage}", f"{s:.1f} s"))
    if kills and "ci" in figures["runs"] and figures["runs"]["ci"]["outcome"] == "done":
        k = kill_trials("ci", work / f"ci-{stamp}", work / f"kill-{stamp}", kills, seed, station)
        figures["kill_resume"] = k
        rows += [("kill -9 trials (ci)", f"{k['kills']} kills, {k['sessions']} sessions, "
                                         f"completed {k['completed']}, {k['wall_s']} s"
                  + (f"; fault: {k['fault']}" if k["fault"] else "")),
                 ("  finished views captured again", str(k["finished_views_recaptured"])),
                 ("  finished views rewritten", str(k["finished_views_rewritten"])),
                 ("  finished leaves commanded again", str(k["finished_leaves_commanded_again"])),
                 ("  same views as uninterrupted", str(k["same_views_as_uninterrupted"])),
                 ("  twin equal to uninterrupted", str(k["twin_equal_to_uninterrupted"]))]
    print(format_table(rows, "station: whole runs on the simulated station"))
    write_json(json_path, "station", {"recipes": recipes, "kills": kills, "seed": seed,
                                      "station": str(station or "config/station.sim.yaml"),
                                      "work": str(work)}, figures)
    print(f"runs kept in {work}")
    return 0


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("station", help="time whole runs (ci, default) and kill -9/resume "
                                            "trials")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.add_argument("--recipes", default="ci,default", help="comma-separated recipes to time")
    b.add_argument("--kills", type=int, default=10, help="kill -9 trials on the ci run (0: none)")
    b.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    b.add_argument("--work", type=Path, default=None, help="where the runs go (default: a temp "
                                                           "folder)")
    b.set_defaults(func=lambda a: run(a.recipes.split(","), a.kills, a.seed, a.json, a.station,
                                      a.work))
