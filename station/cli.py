"""`botanybot`: the station's command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drivers.interfaces import DeviceError
from station.station_file import load_station_file
from station.yaml_source import ConfigError


def _station_cfg(path):
    return load_station_file(path).data


def build_parser() -> argparse.ArgumentParser:
    from sim.cli import (  # the simulator's own tools
        add_bench_calibration,
        add_bench_render,
        add_sim_commands,
    )

    parser = argparse.ArgumentParser(prog="botanybot", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_sim_commands(sub, _station_cfg)
    bench = sub.add_parser("bench", help="benchmarks: print figures and write JSON")
    benchsub = bench.add_subparsers(dest="bench_command", required=True)
    add_bench_render(benchsub, _station_cfg)
    add_bench_calibration(benchsub, _station_cfg)

    sc = sub.add_parser("scan", help="turn the scan turntable and capture every eye at each stop")
    sc.add_argument("--station", type=Path, default=None, help="station file (default: simulated)")
    sc.add_argument("--plant", default=None, help="simulated station only: the built-in plant")
    sc.add_argument("--out", type=Path, required=True, help="scan directory (resumed if present)")
    sc.add_argument("--stops", type=int, default=24)
    sc.set_defaults(func=_scan)
    return parser


def _scan(args) -> int:
    from station.scan import scan
    from station.station_file import open_station

    with open_station(args.station, plant=args.plant, with_arm=False) as st:
        views = scan(st.scan_turntable, st.stereo_cameras, args.out, stops=args.stops)
    print(f"{len(views)} views in {args.out} ({args.stops} stops × "
          f"{sum(len(c.eyes) for c in st.stereo_cameras)} eyes)")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ConfigError, ValueError, FileNotFoundError, DeviceError) as e:
        print(f"botanybot: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("botanybot: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
