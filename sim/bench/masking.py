"""Masking benchmark: IoU of ``reconstruction.masking`` against the simulator's true masks.

``run(station_cfg, plants)`` renders a full scan per plant (and, with ``background=True``, the
same scan of the empty lightbox — the plant moved to the inspection site — as the masker's
per-eye, per-stop background model), prints a table and writes JSON.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from reconstruction.masking import BackgroundModel, LightboxMasker, MaskContext, iou
from sim.bench import format_table, write_json
from sim.bench.render import _with_resolution
from sim.scan_render import render_scan
from sim.station import build_sim_station

DEFAULT_PLANTS = ("pepper-1", "anthurium", "croton")


def empty_lightbox_background(station, stops: int) -> BackgroundModel:
    """Per-eye, per-stop captures with the plant away from the scan turntable."""
    world = station.world
    site, T = world.plant_site, world.T_turntable_plant
    others = [s for s in world.sites if s != site]
    world.move_plant(others[0])
    try:
        empty = render_scan(station, stops=stops, detect=False, progress=False)
    finally:
        world.move_plant(site, T)
    bg = BackgroundModel()
    for v in empty.views:
        bg.add(v.image, eye=v.eye, stop=v.stop)
    return bg


def masking_iou_report(station_cfg: dict, plants=DEFAULT_PLANTS, stops: int = 24, *,
                       background: bool = False, resolution=(640, 360), masker=None) -> dict:
    """{plant: {"ious": [...], "mean", "worst", "seconds_per_view"}}."""
    cfg = _with_resolution(station_cfg, resolution)
    out = {}
    for plant in plants:
        station = build_sim_station(cfg, plant_name=plant, with_arm=False)
        with station:
            scan = render_scan(station, stops=stops, detect=False, progress=False)
            bg = empty_lightbox_background(station, stops) if background else None
        m = masker or LightboxMasker(background=bg)
        if masker is not None and bg is not None and hasattr(m, "background"):
            m.background = bg
        ious, secs = [], []
        for v in scan.views:
            t0 = time.perf_counter()
            pred = m.mask(v.image, MaskContext(eye=v.eye, stop=v.stop))
            secs.append(time.perf_counter() - t0)
            ious.append(iou(pred, v.mask))
        out[plant] = {
            "views": len(ious),
            "mean": round(float(np.mean(ious)), 4),
            "worst": round(float(np.min(ious)), 4),
            "worst_view": f"{scan.views[int(np.argmin(ious))].eye} stop "
                          f"{scan.views[int(np.argmin(ious))].stop}",
            "seconds_per_view": round(float(np.mean(secs)), 4),
            "ious": [round(x, 4) for x in ious],
        }
    return out


def run(station_cfg: dict, plants=DEFAULT_PLANTS, json_path=None, *, stops: int = 24,
        background: bool = False, resolution=(640, 360)) -> dict:
    rep = masking_iou_report(station_cfg, plants, stops, background=background,
                             resolution=resolution)
    rows = [
        (p, f"mean {r['mean']:.4f}  worst {r['worst']:.4f} ({r['worst_view']})  "
            f"{r['views']} views  {1000 * r['seconds_per_view']:.0f} ms/view")
        for p, r in rep.items()
    ]
    rows.append(("targets", "mean ≥ 0.97, worst ≥ 0.93"))
    title = "bench masking" + (" (empty-lightbox background model)" if background else "")
    print(format_table(rows, title))
    settings = {"plants": list(plants), "stops": stops, "background": background,
                "resolution": list(resolution), "masker": "LightboxMasker"}
    return write_json(json_path, "masking", settings, rep)


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("masking", help="lightbox masker IoU against true masks")
    b.add_argument("plants", nargs="*", default=list(DEFAULT_PLANTS))
    b.add_argument("--stops", type=int, default=24)
    b.add_argument("--background", action="store_true",
                   help="also use an empty-lightbox background model")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.set_defaults(func=lambda a: run(load_station_cfg(a.station), a.plants, a.json,
                                      stops=a.stops, background=a.background) and 0)
