"""`botanybot analyze`: segment a point cloud or splat model into the plant's twin."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    a = sub.add_parser("analyze", help="segment, detect and measure leaves: write twin.json")
    a.add_argument("input", type=Path, help="splats.ply, a point-cloud .ply, or .xyz/.txt")
    a.add_argument("--out", type=Path, required=True, help="twin directory to write")
    a.add_argument("--units", choices=["m", "cm", "mm"], default="m")
    a.add_argument("--up", choices=["x", "y", "z", "-x", "-y", "-z"], default="z")
    a.add_argument("--detector", choices=["ours", "paper"], default="ours",
                   help="leaf detector: ours, or the paper's rule (baseline)")
    a.add_argument("--measure", choices=["surface", "paper"], default="surface",
                   help="leaf measures: on the fitted surface, or the paper's box and ellipse")
    a.set_defaults(func=_analyze)


def _analyze(args) -> int:
    from reconstruction.twin import analyze
    from reconstruction.twin.table import format_table

    if (args.out / "twin.json").exists():
        raise ValueError(f"{args.out} already holds a twin; choose another --out")
    twin = analyze(args.input, args.out, args.units, args.up, args.detector, args.measure)
    print(format_table(twin, args.input.stem))
    print(f"twin: {args.out / 'twin.json'} ({len(twin.components)} components, "
          f"{len(twin.leaves())} leaves)")
    return 0
