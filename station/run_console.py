"""Live progress of a run in the terminal: state, stop or leaf, timing; then the summary."""

from __future__ import annotations

import sys
import time


class LiveProgress:
    """Prints one line per state entered and per stop or leaf, with the time since the start."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self._last_state = None

    def _print(self, text: str) -> None:
        print(f"[{time.monotonic() - self.t0:7.1f} s] {text}", file=self.stream, flush=True)

    def on_state(self, run, state: str) -> None:
        if state.endswith(("capturing", "rotating")) and state.split(".")[0] in (
                "calibrating", "scanning") and self._last_state and \
                self._last_state.split(".")[0] == state.split(".")[0]:
            return  # the stop lines say it
        self._last_state = state
        self._print(f"{state}")

    def on_progress(self, run, stage: str, info: dict) -> None:
        if "stop" in info:
            self._print(f"{stage}: stop {info['stop'] + 1}/{info['stops']}")
        elif "leaf" in info:
            self._print(f"{stage}: leaf {info['leaf']} ({info['done'] + 1}/{info['leaves']})")


def print_summary(run, outcome: str, stream=None) -> None:
    out = stream or sys.stdout
    s = run.summary
    report = run.run_dir / "report" / "summary.json"
    if not s and report.exists():  # finished by an earlier session
        import json

        s = json.loads(report.read_text())
    elapsed = time.monotonic() - run.t0
    print(f"run {run.run_dir.name}: {outcome} in {elapsed:.1f} s "
          f"({run.bus.commands if run.bus else 0} device commands)", file=out)
    if outcome == "done":
        cov = s.get("coverage_mean")
        pred = s.get("predicted_coverage_mean")
        print(f"  leaves found {s.get('leaves_found', '?')}, measured "
              f"{s.get('leaves_measured', '?')}, inspected {s.get('leaves_inspected', '?')} "
              f"(short {s.get('leaves_short', 0)}, skipped {s.get('leaves_skipped', 0)}, "
              f"contact {s.get('leaves_contact', 0)}), coverage "
              f"{'—' if cov is None else f'{cov:.2f}'} achieved / "
              f"{'—' if pred is None else f'{pred:.2f}'} predicted", file=out)
        print(f"  twin:   {run.run_dir / 'twin' / 'twin.json'}", file=out)
        if s.get("annotated_twin"):
            print(f"  annotated twin: {s['annotated_twin']}", file=out)
        print(f"  report: {run.run_dir / 'report' / 'summary.json'}", file=out)
        if s.get("page"):
            print(f"  page:   {s['page']} (open it in a browser)", file=out)
    elif run.fault_info:
        f = run.fault_info
        print(f"  fault in {f['state']} ({f['error']}): {f['message']}", file=out)
    if outcome != "done":
        print(f"  continue with: botanybot resume {run.run_dir}", file=out)
    print(f"  journal: {run.run_dir / 'journal.jsonl'}", file=out)
