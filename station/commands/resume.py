"""`botanybot resume RUN_DIR`: continue a run after a fault, an e-stop, a crash or kill -9."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    r = sub.add_parser("resume", help="continue a run from its journal without redoing "
                                      "finished work")
    r.add_argument("run_dir", type=Path, help="the run directory (runs/<run-id>)")
    r.add_argument("--quiet", action="store_true", help="no live progress")
    r.add_argument("--force", action="store_true", help="also continue a run that was aborted")
    r.set_defaults(func=_resume)


def _resume(args) -> int:
    from station.commands.run import execute
    from station.journal import replay
    from station.run import open_run

    if not (args.run_dir / "journal.jsonl").exists():
        # created, then stopped before its first record: nothing done yet, start it
        print(f"resuming {args.run_dir}: nothing journaled yet; starting it")
        return execute(open_run, args.run_dir, quiet=args.quiet, force=args.force)
    h = replay(args.run_dir)
    if h.outcome == "done":
        print(f"{args.run_dir}: already done; nothing to resume")
        return 0
    print(f"resuming {args.run_dir}: done so far: {', '.join(h.stages_done) or 'nothing'}"
          f"{'; last state ' + h.last_state if h.last_state else ''}")
    return execute(open_run, args.run_dir, quiet=args.quiet, force=args.force)
