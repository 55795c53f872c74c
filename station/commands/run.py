"""`botanybot run [RECIPE]`: the main job — the whole station, end to end, journaled."""

from __future__ import annotations

from pathlib import Path

EXIT = {"done": 0, "fault": 3, "aborted": 4, "e_stopped": 5}


def register(sub) -> None:
    r = sub.add_parser("run", help="run the station end to end (default: default recipe, "
                                   "simulated station, pepper-1)")
    r.add_argument("recipe", nargs="?", default=None,
                   help="recipe file or built-in name (default, ci); default: default")
    r.add_argument("--station", type=Path, default=None,
                   help="station file (default: the simulated station)")
    r.add_argument("--out", type=Path, default=None,
                   help="run directory to create (default: runs/<run-id>)")
    r.add_argument("--quiet", action="store_true", help="no live progress")
    r.set_defaults(func=_run)


def _run(args) -> int:
    from station.run import create_run, open_run

    run_dir = create_run(args.recipe, args.station, args.out)
    print(f"run directory: {run_dir}")
    return execute(open_run, run_dir, quiet=args.quiet)


def execute(open_run, run_dir, *, quiet: bool = False, force: bool = False) -> int:
    """Open, run with live progress and operator signals, print the summary; exit status."""
    import signal

    from station.run_console import LiveProgress, print_summary

    live = None if quiet else LiveProgress()
    run = open_run(run_dir, progress=live and live.on_progress, on_state=live and live.on_state,
                   force=force)

    # Ctrl-C is the e-stop (all motion stops at once; resume later); SIGTERM aborts at the
    # next step; SIGUSR1 / SIGUSR2 pause and resume.
    handlers = {signal.SIGINT: lambda *_: run.press_e_stop("SIGINT (Ctrl-C)"),
                signal.SIGTERM: lambda *_: run.request("abort"),
                signal.SIGUSR1: lambda *_: run.request("pause"),
                signal.SIGUSR2: lambda *_: run.request("resume")}
    old = {s: signal.signal(s, h) for s, h in handlers.items()}
    try:
        outcome = run.execute()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    print_summary(run, outcome)
    return EXIT.get(outcome, 1)
