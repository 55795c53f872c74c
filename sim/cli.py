"""The simulator's commands: `botanybot sim …` and `botanybot bench …`.

``station/cli.py`` registers these; they may read ground truth because they are the
simulator's own tools (plant tables, truth-posed renders, benchmarks), not the controller.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.plants.generator import build_plant
from sim.plants.presets import preset_names
from sim.plants.table import format_plant_table, plant_summary_rows


def add_sim_commands(sub, load_station_cfg) -> None:
    """Add `sim plants` and `sim render` under ``sub`` (an argparse subparsers object)."""
    sim = sub.add_parser("sim", help="the simulated station: plants and renders")
    simsub = sim.add_subparsers(dest="sim_command", required=True)

    p = simsub.add_parser("plants", help="table of the built-in plant presets")
    p.add_argument("--seed", type=int, default=None, help="generator seed (default: the preset's)")
    p.set_defaults(func=lambda a: _plants(a))

    r = simsub.add_parser("render", help="render a posed 24-stop × 4-eye scan and a contact sheet")
    r.add_argument("--plant", default="pepper-1", help=f"one of: {', '.join(preset_names())}")
    r.add_argument("--out", required=True, type=Path, help="output directory")
    r.add_argument("--station", type=Path, default=None, help="station file (default: simulated)")
    r.add_argument("--stops", type=int, default=24)
    r.add_argument("--seed", type=int, default=None)
    r.set_defaults(func=lambda a: _render(a, load_station_cfg))


def add_bench_commands(benchsub, load_station_cfg) -> None:
    """Add every `bench` command: each module in `sim/bench/` with a ``register`` function."""
    import importlib
    import pkgutil

    import sim.bench

    for info in sorted(pkgutil.iter_modules(sim.bench.__path__), key=lambda m: m.name):
        mod = importlib.import_module(f"sim.bench.{info.name}")
        if hasattr(mod, "register"):
            mod.register(benchsub, load_station_cfg)


def _plants(args: argparse.Namespace) -> int:
    plants = [build_plant(n, args.seed) for n in preset_names()]
    print(format_plant_table(plant_summary_rows(plants)))
    return 0


def _render(args: argparse.Namespace, load_station_cfg) -> int:
    from sim.scan_render import render_scan, write_scan
    from sim.station import build_sim_station

    if args.plant not in preset_names():
        build_plant(args.plant)  # raises the generator's clear error
    station = build_sim_station(
        load_station_cfg(args.station), plant_name=args.plant, seed=args.seed, with_arm=False
    )
    with station:
        scan = render_scan(station, stops=args.stops)
    sheet = write_scan(scan, station, args.out)
    found, visible = scan.marker_stats
    print(f"{len(scan.views)} views of {args.plant} in {scan.render_seconds:.1f} s → {args.out}")
    print(f"turntable markers found in the views where visible: {found}/{visible}")
    print(f"contact sheet: {sheet}")
    return 0
