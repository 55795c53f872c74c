"""Calibration bench: camera-to-plant poses from the turntable ring and the pot marker, scored
against simulator truth.

The sim world always has the plant on the plate, so each plant's scan calibrates from its own
plant-on views: the plant hides some ring markers in some views (the realistic case), and
views with no ring marker get their pose from the per-eye joint fit instead of being dropped.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from reconstruction.calibration import calibrate_scan, estimate_plant_frame, pose_error
from sim.bench import format_table, write_json
from sim.station import build_sim_station

TARGETS = {"median_mm": 1.0, "median_deg": 0.1, "worst_mm": 3.0, "worst_deg": 0.3,
           "views_kept_min_of_96": 94}


def pot_marker_geometry(plant) -> tuple[float, float]:
    """(pot_radius_at_marker, marker_height) of a sim plant: what a recipe would store."""
    T = plant.marker.T_parent_marker
    return float(-T[1, 3]), float(T[2, 3])


def capture_scan(station, stops: int):
    """Turn through ``stops`` even stops, capture every eye; truth read right after each."""
    world = station.world
    frames_by_stop, angles, truth = {}, {}, {}
    eyes = station.scan_eyes()
    for k in range(stops):
        angles[k] = station.scan_turntable.rotate_to(2 * np.pi * k / stops)
        frames_by_stop[k] = [f for cam in station.stereo_cameras for f in cam.capture()]
        T_plant_world = np.linalg.inv(world.T_world_plant())
        for eye in eyes:
            truth[(eye.name, k)] = T_plant_world @ eye.camera.T_world_cam
    intrinsics = {e.name: e.intrinsics for e in eyes}
    return frames_by_stop, angles, intrinsics, truth


def evaluate_plant(station_cfg: dict, plant: str, stops: int = 24, seed: int | None = None):
    station = build_sim_station(station_cfg, plant_name=plant, seed=seed, with_arm=False)
    t0 = time.perf_counter()
    with station:
        frames, angles, intrinsics, truth = capture_scan(station, stops)
    capture_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    calib = calibrate_scan(frames, angles, intrinsics)
    r, h = pot_marker_geometry(station.world.plant)
    plant_est = estimate_plant_frame(calib, pot_radius_at_marker=r, marker_height=h)
    calib_s = time.perf_counter() - t0
    pos, rot, pos_d, rot_d = [], [], [], []
    for (eye, k), T_true in truth.items():
        p, a = pose_error(calib.T_plant_cam(eye, k), T_true)
        pos.append(1000 * p)
        rot.append(a)
        if calib.derived(eye, k):
            pos_d.append(1000 * p)
            rot_d.append(a)
    pf_p, pf_a = pose_error(plant_est.T_turntable_plant, station.world.T_turntable_plant)
    fig = {
        "views": calib.views_total,
        "views_kept": calib.views_kept,
        "views_paper_rule": calib.views_paper_rule,
        "views_derived": sum(calib.derived(e, k) for e, k in truth),
        "median_mm": float(np.median(pos)),
        "worst_mm": float(np.max(pos)),
        "median_deg": float(np.median(rot)),
        "worst_deg": float(np.max(rot)),
        "derived_worst_mm": float(np.max(pos_d)) if pos_d else None,
        "derived_worst_deg": float(np.max(rot_d)) if rot_d else None,
        "rms_px": {e: round(v, 3) for e, v in calib.rms_px.items()},
        "plant_frame_mm": 1000 * pf_p,
        "plant_frame_deg": pf_a,
        "pot_marker_views": plant_est.views_used,
        "pot_marker_rms_px": plant_est.rms_px,
        "capture_seconds": capture_s,
        "calibrate_seconds": calib_s,
    }
    return fig, calib


def run(station_cfg: dict, plants=("pepper-1", "anthurium", "croton"), json_path=None,
        stops: int = 24, print_table: bool = True) -> dict:
    figures: dict = {}
    rows: list[tuple[str, str]] = []
    for plant in plants:
        fig, _ = evaluate_plant(station_cfg, plant, stops)
        figures[plant] = fig
        ok = all(fig[k] <= TARGETS[k] for k in ("median_mm", "median_deg", "worst_mm", "worst_deg"))
        ok = ok and fig["views_kept"] >= fig["views"] * TARGETS["views_kept_min_of_96"] / 96
        fig["meets_targets"] = bool(ok)
        rows += [
            (plant, "meets targets" if ok else "MISSES targets"),
            ("  views kept / paper rule / derived",
             f"{fig['views_kept']} / {fig['views_paper_rule']} / {fig['views_derived']}"
             f" of {fig['views']}"),
            ("  T_plant_cam position median / worst",
             f"{fig['median_mm']:.2f} / {fig['worst_mm']:.2f} mm  (≤ 1 / ≤ 3)"),
            ("  T_plant_cam rotation median / worst",
             f"{fig['median_deg']:.3f} / {fig['worst_deg']:.3f} °  (≤ 0.1 / ≤ 0.3)"),
            ("  plant frame error",
             f"{fig['plant_frame_mm']:.2f} mm, {fig['plant_frame_deg']:.3f} °"
             f" ({fig['pot_marker_views']} pot-marker views, {fig['pot_marker_rms_px']:.2f} px)"),
            ("  ring reprojection RMS",
             ", ".join(f"{e} {v:.2f}" for e, v in fig["rms_px"].items()) + " px"),
            ("  time capture / calibrate",
             f"{fig['capture_seconds']:.1f} / {fig['calibrate_seconds']:.2f} s"),
        ]
    settings = {"plants": list(plants), "stops": stops, "targets": TARGETS,
                "calibrated_from": "the plant-on scan itself (no empty-turntable pass)"}
    if print_table:
        print(format_table(rows, f"calibration: {stops} stops, T_plant_cam vs truth"))
    return write_json(json_path, "calibration", settings, figures)


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("calibration",
                            help="camera poses from the ArUco ring vs truth on three presets")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.set_defaults(func=lambda a: run(load_station_cfg(a.station), json_path=a.json) and 0)
