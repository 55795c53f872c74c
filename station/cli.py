"""`botanybot`: the station's command line."""

from __future__ import annotations

import argparse
import sys

from drivers.interfaces import DeviceError
from station.commands import register_all, station_cfg
from station.yaml_source import ConfigError


def build_parser() -> argparse.ArgumentParser:
    from sim.cli import add_bench_commands, add_sim_commands  # the simulator's own tools

    parser = argparse.ArgumentParser(prog="botanybot", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_sim_commands(sub, station_cfg)
    bench = sub.add_parser("bench", help="benchmarks: print figures and write JSON")
    add_bench_commands(bench.add_subparsers(dest="bench_command", required=True), station_cfg)
    register_all(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ConfigError, ValueError, FileNotFoundError, FileExistsError, DeviceError) as e:
        print(f"botanybot: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("botanybot: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
