"""`botanybot bench render`: time a full 96-view scan of pepper-1 at 640×360 and score markers."""

from __future__ import annotations

import time
from pathlib import Path

from sim.bench import format_table, write_json
from sim.scan_render import render_scan
from sim.station import build_sim_station


def run(
    station_cfg: dict,
    *,
    plant: str = "pepper-1",
    stops: int = 24,
    resolution: tuple[int, int] = (640, 360),
    json_path=None,
    progress: bool = True,
) -> dict:
    cfg = _with_resolution(station_cfg, resolution)
    t0 = time.perf_counter()
    station = build_sim_station(cfg, plant_name=plant, with_arm=False)
    build_s = time.perf_counter() - t0
    with station:
        scan = render_scan(station, stops=stops, progress=progress)
    found, visible = scan.marker_stats
    n = len(scan.views)
    figures = {
        "views": n,
        "render_seconds": round(scan.render_seconds, 3),
        "seconds_per_view": round(scan.render_seconds / n, 4),
        "station_build_seconds": round(build_s, 3),
        "simulated_scan_seconds": round(scan.sim_seconds, 2),
        "markers_visible": visible,
        "markers_detected_of_visible": found,
        "marker_detection_rate": round(found / visible, 4) if visible else None,
        "views_with_a_marker_detected": sum(bool(v.markers_detected) for v in scan.views),
        "target_render_seconds": 60.0,
        "target_marker_detection_rate": 0.95,
    }
    settings = {
        "plant": plant,
        "stops": stops,
        "eyes": len(station.scan_eyes()),
        "resolution": list(resolution),
        "triangles_plant": sum(len(c.mesh.faces) for c in station.world.plant.components),
    }
    rows = [
        ("plant", plant),
        ("views", f"{n} ({stops} stops × {len(station.scan_eyes())} eyes)"),
        ("resolution", f"{resolution[0]}×{resolution[1]}"),
        ("render time", f"{scan.render_seconds:.1f} s  (target ≤ 60 s)"),
        ("per view", f"{1000 * scan.render_seconds / n:.0f} ms"),
        ("station build", f"{build_s:.2f} s"),
        (
            "markers found / visible",
            f"{found} / {visible}  ({100 * found / max(visible, 1):.1f} %, target ≥ 95 %)",
        ),
        ("scan time on the station", f"{scan.sim_seconds:.0f} s (simulated clock)"),
    ]
    print(format_table(rows, "bench render"))
    return write_json(json_path, "render", settings, figures)


def _with_resolution(cfg: dict, resolution) -> dict:
    """A copy of the station description with every scan eye at ``resolution``, lenses scaled."""
    import copy

    cfg = copy.deepcopy(cfg)
    w, h = resolution
    for cam in cfg["scan"]["stereo_cameras"]:
        w0, h0 = cam["resolution"]
        for side in ("left", "right"):
            lens = cam[side]
            lens["fx"] *= w / w0
            lens["cx"] *= w / w0
            lens["fy"] *= h / h0
            lens["cy"] *= h / h0
        cam["resolution"] = [w, h]
    return cfg


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("render", help="time a 96-view scan render of pepper-1 at 640×360")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.add_argument("--plant", default="pepper-1")
    b.set_defaults(func=lambda a: _main(a, load_station_cfg))


def _main(args, load_station_cfg) -> int:
    run(load_station_cfg(args.station), plant=args.plant, json_path=args.json)
    if args.json:
        print(f"figures written to {args.json}")
    return 0
