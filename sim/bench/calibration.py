"""Calibration bench: camera-to-plant poses from the turntable ring and the pot tags, the
default masker's masks of the same frames, and every eye's lens (ChArUco intrinsics) and each
ZED's stereo extrinsics, scored against simulator truth.

The sim world always has the plant on the plate, so each plant's scan calibrates from its own
plant-on views: the plant hides some ring markers in some views (the realistic case), and
views with no ring marker get their pose from the per-eye joint fit instead of being dropped.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from reconstruction.calibration import (
    DEFAULT_CORNER_REFINEMENT,
    calibrate_scan,
    estimate_plant_frame,
    pose_error,
)
from reconstruction.intrinsics import (
    CHARUCO,
    CharucoSpec,
    calibrate_intrinsics,
    stereo_extrinsics,
)
from reconstruction.marker_layout import POT_TAGS
from reconstruction.masking import LightboxMasker, MaskContext, iou
from sim import ids
from sim.bench import format_table, write_json
from sim.render.markers import charuco_part
from sim.render.props import lightbox_parts
from sim.render.scene import RayScene
from sim.station import build_sim_station

TARGETS = {"median_mm": 1.0, "median_deg": 0.1, "worst_mm": 3.0, "worst_deg": 0.3,
           "views_kept_min_of_96": 94, "mask_mean_iou": 0.97, "mask_worst_iou": 0.93}


def capture_scan(station, stops: int, masks: dict | None = None):
    """Turn through ``stops`` even stops, capture every eye; truth read right after each
    (poses; and, into ``masks``, (eye, stop) → the true plant mask)."""
    world = station.world
    frames_by_stop, angles, truth = {}, {}, {}
    eyes = station.scan_eyes()
    for k in range(stops):
        angles[k] = station.scan_turntable.rotate_to(2 * np.pi * k / stops)
        frames_by_stop[k] = [f for cam in station.stereo_cameras for f in cam.capture()]
        T_plant_world = np.linalg.inv(world.T_world_plant())
        for eye in eyes:
            truth[(eye.name, k)] = T_plant_world @ eye.camera.T_world_cam
            if masks is not None:
                masks[(eye.name, k)] = ids.is_plant(world.last_truth[eye.name].ids)
    intrinsics = {e.name: e.intrinsics for e in eyes}
    return frames_by_stop, angles, intrinsics, truth


def stereo_pairs(station) -> list:
    """(left eye, right eye, T_left_right): each ZED's factory extrinsics, as its driver says."""
    return [(*cam.eyes, cam.T_left_right) for cam in station.stereo_cameras]


def mask_ious(frames_by_stop: dict, true_masks: dict, masker=None) -> dict:
    """The default masker on every captured frame, IoU against the true masks."""
    masker = masker or LightboxMasker()
    ious, secs = {}, []
    for k, frames in frames_by_stop.items():
        for f in frames:
            t0 = time.perf_counter()
            pred = masker.mask(f.image, MaskContext(eye=f.camera, stop=k))
            secs.append(time.perf_counter() - t0)
            ious[(f.camera, k)] = iou(pred, true_masks[(f.camera, k)])
    worst = min(ious, key=ious.get)
    return {"mean": float(np.mean(list(ious.values()))), "worst": float(ious[worst]),
            "worst_view": f"{worst[0]} stop {worst[1]}", "seconds_per_view": float(np.mean(secs))}


# board positions (m, in the left eye's frame) spread over the field of view, each tilted its
# own way: what an operator waving a ChArUco board in front of a ZED does
BOARD_CENTRES = [(-0.12, -0.07), (0.06, -0.09), (0.24, -0.07), (-0.12, 0.07), (0.06, 0.0),
                 (0.24, 0.07), (0.06, 0.09), (-0.02, 0.0)]


def T_cam_board(i: int, spec: CharucoSpec) -> np.ndarray:
    """Board pose ``i`` in the left eye's frame (board frame: cv2.aruco's ChArUco frame)."""
    x, y = BOARD_CENTRES[i]
    tilt = 0.5 * np.array([np.cos(i * 2.4), np.sin(i * 2.4), 0.0]) + [0, 0, 0.1 * (i % 3)]
    R = cv2.Rodrigues(tilt)[0]
    w, h = spec.squares_x * spec.square, spec.squares_y * spec.square
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.array([x, y, 0.3 + 0.03 * (i % 3)]) - R @ [w / 2, h / 2, 0]
    return T


def render_board_pairs(left_cam, right_cam, spec: CharucoSpec, n: int = len(BOARD_CENTRES)):
    """(left, right) images of a ChArUco board at ``n`` poses in the empty lightbox."""
    pairs = []
    for i in range(n):
        part = charuco_part(spec.squares_x, spec.squares_y, spec.square, spec.marker,
                            spec.dictionary, left_cam.T_world_cam @ T_cam_board(i, spec), 1500)
        scene = RayScene([part] + lightbox_parts())
        pairs.append(tuple(scene.render(c, rng=np.random.default_rng(10 * i + j)).rgb
                           for j, c in enumerate((left_cam, right_cam))))
    return pairs


def lens_figures(station_cfg: dict, spec: CharucoSpec = CHARUCO) -> dict:
    """ChArUco intrinsics of every eye and each ZED's stereo extrinsics, against the sim's."""
    station = build_sim_station(station_cfg, with_arm=False)
    out = {"board": f"{spec.squares_x}×{spec.squares_y} squares of {1000 * spec.square:.0f} mm",
           "views_per_eye": len(BOARD_CENTRES), "eyes": {}, "stereo": {}}
    for cam in station.stereo_cameras:
        eyes = (cam.left, cam.right)
        pairs = render_board_pairs(eyes[0].camera, eyes[1].camera, spec)
        for j, eye in enumerate(eyes):
            cal = calibrate_intrinsics([p[j] for p in pairs], spec)
            K, T = cal.intrinsics, eye.intrinsics
            out["eyes"][eye.name] = {
                "fx_err_pct": 100 * (K.fx / T.fx - 1), "fy_err_pct": 100 * (K.fy / T.fy - 1),
                "cx_err_px": K.cx - T.cx, "cy_err_px": K.cy - T.cy, "rms_px": cal.rms_px,
                "views_used": len(cal.views_used)}
        T_lr, rms = stereo_extrinsics(pairs, eyes[0].intrinsics, eyes[1].intrinsics, spec)
        p, a = pose_error(T_lr, cam.T_left_right)
        out["stereo"][cam.name] = {"mm": 1000 * p, "deg": a, "rms_px": rms}
    return out


def evaluate_plant(station_cfg: dict, plant: str, stops: int = 24, seed: int | None = None,
                   masks: bool = True):
    station = build_sim_station(station_cfg, plant_name=plant, seed=seed, with_arm=False)
    t0 = time.perf_counter()
    true_masks = {} if masks else None
    with station:
        frames, angles, intrinsics, truth = capture_scan(station, stops, true_masks)
        pairs = stereo_pairs(station)
    capture_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    calib = calibrate_scan(frames, angles, intrinsics, stereo_pairs=pairs)
    plant_est = estimate_plant_frame(calib)  # tag distance and height fitted, not given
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
        "pot_tag_detections": plant_est.detections_used,
        "pot_tag_detections_rejected": plant_est.detections_rejected,
        "pot_tag_ids_seen": plant_est.tag_ids_seen,
        "pot_tag_rms_px": plant_est.rms_px,
        "plant_yaw_sigma_deg": plant_est.yaw_sigma_deg,
        "capture_seconds": capture_s,
        "calibrate_seconds": calib_s,
    }
    if masks:
        fig["masks"] = mask_ious(frames, true_masks)
    return fig, calib


def run(station_cfg: dict, plants=("pepper-1", "anthurium", "croton"), json_path=None,
        stops: int = 24, print_table: bool = True, lenses: bool = True) -> dict:
    figures: dict = {}
    rows: list[tuple[str, str]] = []
    for plant in plants:
        fig, _ = evaluate_plant(station_cfg, plant, stops)
        figures[plant] = fig
        ok = all(fig[k] <= TARGETS[k] for k in ("median_mm", "median_deg", "worst_mm", "worst_deg"))
        ok = ok and fig["views_kept"] >= fig["views"] * TARGETS["views_kept_min_of_96"] / 96
        m = fig["masks"]
        ok = (ok and m["mean"] >= TARGETS["mask_mean_iou"]
              and m["worst"] >= TARGETS["mask_worst_iou"])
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
             f" (fit's yaw 1σ {fig['plant_yaw_sigma_deg']:.3f} °)"
             f" ({fig['pot_tag_detections']} pot-tag detections, {fig['pot_tag_rms_px']:.2f} px)"),
            ("  ring reprojection RMS",
             ", ".join(f"{e} {v:.2f}" for e, v in fig["rms_px"].items()) + " px"),
            ("  masks IoU mean / worst (LightboxMasker)",
             f"{m['mean']:.4f} / {m['worst']:.4f} ({m['worst_view']})  (≥ 0.97 / ≥ 0.93)"),
            ("  time capture / calibrate",
             f"{fig['capture_seconds']:.1f} / {fig['calibrate_seconds']:.2f} s"),
        ]
    if lenses:
        lf = lens_figures(station_cfg)
        figures["lenses"] = lf
        rows.append((f"lenses: ChArUco {lf['board']}, {lf['views_per_eye']} views per eye", ""))
        for e, f in lf["eyes"].items():
            rows.append((f"  {e} fx / fy / cx / cy error",
                         f"{f['fx_err_pct']:+.2f} % / {f['fy_err_pct']:+.2f} % / "
                         f"{f['cx_err_px']:+.2f} px / {f['cy_err_px']:+.2f} px "
                         f"(RMS {f['rms_px']:.2f} px)"))
        for c, f in lf["stereo"].items():
            rows.append((f"  {c} T_left_right error",
                         f"{f['mm']:.2f} mm, {f['deg']:.3f} ° (RMS {f['rms_px']:.2f} px)"))
    settings = {"plants": list(plants), "stops": stops, "targets": TARGETS,
                "calibrated_from": "the plant-on scan itself (no empty-turntable pass)",
                "stereo": "each ZED's right eye tied to its left by the factory extrinsics",
                "plant_frame": f"{len(POT_TAGS.ids)} pot tags {list(POT_TAGS.ids)}, "
                               f"{1000 * POT_TAGS.size:.0f} mm; distance and height fitted",
                "corner_refinement": DEFAULT_CORNER_REFINEMENT,
                "masker": "LightboxMasker() defaults, no background model, same frames",
                "lenses": "ChArUco board, boards rendered in the empty lightbox"
                          if lenses else "skipped"}
    if print_table:
        print(format_table(rows, f"calibration: {stops} stops, T_plant_cam vs truth"))
    return write_json(json_path, "calibration", settings, figures)


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("calibration",
                            help="camera poses, masks and lenses vs truth on three presets")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.add_argument("--no-lenses", action="store_true", help="skip the ChArUco lens part")
    b.set_defaults(func=lambda a: run(load_station_cfg(a.station), json_path=a.json,
                                      lenses=not a.no_lenses) and 0)
