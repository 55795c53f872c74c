"""`botanybot calibrate`: scan (or take a scan folder), calibrate, mask → a capture dataset."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    c = sub.add_parser(
        "calibrate",
        help="calibrate a plant-on scan and write its capture dataset (scans first if no "
             "SCAN_DIR); `calibrate hand-eye`: the inspection camera in the robot base",
        description="With SCAN_DIR (the output of `botanybot scan`): calibrate it and write "
                    "calibration.json and the nerfstudio dataset (transforms.json in the plant "
                    "frame, images/, masks/) into --out.  Without: scan first into OUT/scan "
                    "(resumed if there), then write the dataset into OUT/capture.  A finished "
                    "output is kept, never overwritten.  `botanybot calibrate hand-eye --out "
                    "FILE`: the operator clamps the board on the flange, the arm shows it to "
                    "the inspection camera, the fit (T_base_cam) goes to FILE; name FILE in "
                    "the station file as inspection.camera.hand_eye and runs use it.")
    c.add_argument("scan_dir", nargs="?", type=Path, default=None,
                   metavar="SCAN_DIR | hand-eye")
    c.add_argument("--station", type=Path, default=None, help="station file (default: simulated)")
    c.add_argument("--plant", default=None, help="simulated station only: the built-in plant")
    c.add_argument("--out", type=Path, required=True)
    c.add_argument("--stops", type=int, default=24, help="stops when scanning first")
    c.add_argument("--masking", choices=("lightbox", "sam2", "none"), default="lightbox")
    c.add_argument("--sam2-checkpoint", type=Path, default=None,
                   help="local SAM 2 checkpoint (with --masking sam2); never downloaded")
    c.add_argument("--check-against", type=Path, default=None, metavar="CALIB_DIR",
                   help="an earlier pass's calibration folder: refuse if a camera moved")
    c.add_argument("--tag-distance", type=float, default=None,
                   help="m, pot tag centre to pot axis (default: fitted)")
    c.add_argument("--tag-height", type=float, default=None,
                   help="m, pot tag centre above the pot bottom (default: fitted, pot on plate)")
    c.add_argument("--poses", type=int, default=10,
                   help="hand-eye: board presentations to plan (at least 4 must be seen)")
    c.add_argument("--seed", type=int, default=0, help="hand-eye: seed of the pose search")
    c.set_defaults(func=_calibrate)


def _hand_eye(args) -> int:
    """`botanybot calibrate hand-eye`: T_base_cam into --out (a file; never overwritten)."""
    import os

    from plans.errors import PlanningError
    from plans.hand_eye import HandEyeError
    from station.hand_eye_setup import calibrate_hand_eye, write_result
    from station.station_file import load_station_file, open_station, station_path

    out = args.out
    if out.exists():
        raise FileExistsError(f"{out} exists; a calibration is never overwritten (give a new "
                              f"--out)")
    if args.poses < 4:
        raise ValueError(f"--poses {args.poses}: the hand-eye fit needs at least 4 views")
    doc = load_station_file(args.station)
    with open_station(args.station, plant=args.plant, with_arm=True) as st:
        try:
            he = calibrate_hand_eye(st, doc.data, poses=args.poses, seed=args.seed)
        except (HandEyeError, PlanningError) as e:
            raise ValueError(f"hand-eye calibration failed: {e}") from e
    out.parent.mkdir(parents=True, exist_ok=True)
    station = station_path(args.station)
    write_result(he, out, source="botanybot calibrate hand-eye", station=str(station))
    r = he.result
    rel = os.path.relpath(out.resolve(), station.resolve().parent)
    rel = out.resolve() if rel.startswith("..") else rel
    print(f"hand-eye: board seen in {sum(he.seen)} of {len(he.seen)} views, {r.poses_used} "
          f"used, reprojection {r.rms_px:.3f} px, residual {r.residual_mm:.3f} mm / "
          f"{r.residual_deg:.4f}°; written to {out}")
    print(f"to use it, add under inspection.camera in {station}:\n    hand_eye: {rel}")
    return 0


def _calibrate(args) -> int:
    from reconstruction.calibration import CalibrationError
    from reconstruction.capture import (
        CALIBRATION_FILE,
        camera_model_from_devices,
        dataset_from_scan,
        write_camera_model,
    )
    from reconstruction.dataset import read_dataset
    from reconstruction.masking import MaskingError
    from station.scan import scan
    from station.station_file import open_station

    if args.scan_dir is not None and str(args.scan_dir) == "hand-eye":
        return _hand_eye(args)
    scan_dir = args.scan_dir
    out = args.out if scan_dir is not None else args.out / "capture"
    if scan_dir is not None and not (scan_dir / "frames.jsonl").is_file():
        raise FileNotFoundError(f"{scan_dir}: not a scan folder (no frames.jsonl)")
    with open_station(args.station, plant=args.plant, with_arm=False) as st:
        cameras = camera_model_from_devices(st.stereo_cameras)
        if scan_dir is None:
            scan_dir = args.out / "scan"
            scan(st.scan_turntable, st.stereo_cameras, scan_dir, stops=args.stops)
    try:
        write_camera_model(scan_dir, cameras)
        path = dataset_from_scan(scan_dir, args.check_against, out, cameras=cameras,
                                 masking=args.masking, sam2_checkpoint=args.sam2_checkpoint,
                                 tag_distance=args.tag_distance, tag_height=args.tag_height)
    except (CalibrationError, MaskingError, FileExistsError) as e:
        raise ValueError(str(e)) from e
    ds = read_dataset(path.parent, validate=False)
    m = ds.meta
    print(f"{len(ds)} views in {path.parent} ({m.get('views_derived', 0)} with derived poses; "
          f"the paper's drop-on-miss rule keeps {m.get('views_paper_rule', '?')}); "
          f"calibration in {path.parent / CALIBRATION_FILE}")
    return 0
