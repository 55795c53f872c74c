"""Registration bench: hand-eye calibration (camera in the robot base) and the plant's pose in the
robot base at the inspection site, both scored against simulator truth.

Per preset: a fresh station (sensor noise on), the calibration board clamped on the flange
with a seeded clamp error, the pot put on the inspection plate at a random offset and yaw; the
arm shows the board at N configurations (planned, executed through the Arm interface), then
parks; the plate turns through the registration angles and the plant is registered from the
pot tags with the fitted T_base_cam.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from plans.collision_world import CollisionWorld
from plans.hand_eye import (
    camera_guess,
    keep_out_plant,
    pose_error,
    presentation_poses,
    run_hand_eye,
)
from plans.hand_eye_board import load_calibration_board
from plans.kinematics import IKSolver
from plans.robot_model import RobotModel
from plans.site import load_inspection_site
from reconstruction.registration import DEFAULT_ANGLES, register_at_inspection
from sim.arm_marker import mount_calibration_board
from sim.bench import format_table, write_json
from sim.plants.presets import preset_names
from sim.station import build_sim_station
from sim.world import rot_z

TARGETS = {"hand_eye_mm": 2.0, "hand_eye_deg": 0.2}
PRESETS = tuple(preset_names())  # all eight


def run_one(station_cfg: dict, preset: str, seed: int, poses: int, angles) -> dict:
    st = build_sim_station(station_cfg, plant_name=preset, seed=seed)
    rng = np.random.default_rng([seed, 99])
    T_tt_plant = rot_z(rng.uniform(-np.pi, np.pi))
    T_tt_plant[:2, 3] = rng.uniform(-0.01, 0.01, 2)
    st.world.move_plant("inspection", T_tt_plant)
    mount = mount_calibration_board(st, seed=seed)
    site = load_inspection_site(station_cfg)
    robot = RobotModel(T_world_base=site.T_world_base)
    world = CollisionWorld(robot, site.obstacles, clearance=site.clearance,
                           self_clearance=site.self_clearance, workspace=site.workspace)
    keep_out_plant(world, site.turntable_position)
    board = load_calibration_board()
    row = {"preset": preset, "seed": seed}
    with st:
        cam, arm = st.inspection_camera, st.arm
        T_base_cam_true = np.linalg.inv(arm.T_world_base) @ cam.camera.T_world_cam
        t0 = time.perf_counter()
        qs = presentation_poses(world, IKSolver(robot, seed=seed), board,
                                camera_guess(world, site.turntable_position), cam.intrinsics,
                                arm.joint_positions(), count=poses, seed=seed)
        t1 = time.perf_counter()
        sim_t0 = st.world.clock.now()
        he = run_hand_eye(arm, cam, world, board, qs)
        t2 = time.perf_counter()
        r = he.result
        dp, da = pose_error(r.T_base_cam, T_base_cam_true)
        cp, ca = pose_error(r.closed_form, T_base_cam_true)
        bp, ba = pose_error(r.T_flange_board, mount.T_flange_board_true)
        row.update({
            "poses_planned": len(qs), "poses_seen": int(sum(he.seen)),
            "hand_eye_mm": dp * 1000, "hand_eye_deg": da,
            "closed_form_mm": cp * 1000, "closed_form_deg": ca,
            "board_mount_mm": bp * 1000, "board_mount_deg": ba,
            "hand_eye_rms_px": r.rms_px, "pose_search_s": t1 - t0, "hand_eye_s": t2 - t1,
            "hand_eye_sim_s": st.world.clock.now() - sim_t0, "hand_eye_notes": r.notes})
        mount.unmount()
        reg = register_at_inspection(st.inspection_turntable, cam, T_base_cam=r.T_base_cam,
                                     angles=angles)
        t3 = time.perf_counter()
        T_base_world = np.linalg.inv(arm.T_world_base)
        truth = T_base_world @ st.world.T_world_plant()
        enc = st.inspection_turntable.status().angle
        est = reg.T_base_plant(enc + reg.stop_correction[0])
        pp, pa = pose_error(est, truth)
        reg_true_cam = reg.T_cam_plant(enc + reg.stop_correction[0])
        T_cam_plant_true = np.linalg.inv(cam.camera.T_world_cam) @ st.world.T_world_plant()
        qp, qa = pose_error(reg_true_cam, T_cam_plant_true)
        # the plate turned to a new angle: the registration predicts where the plant is then
        new = float(angles[1] + angles[2]) / 2 if len(angles) > 2 else np.pi / 2
        enc2 = st.inspection_turntable.rotate_to(new)
        np_, na = pose_error(reg.T_base_plant(enc2), T_base_world @ st.world.T_world_plant())
        row.update({"plant_base_mm": pp * 1000, "plant_base_deg": pa,
                    "plant_cam_mm": qp * 1000, "plant_cam_deg": qa,
                    "plant_base_new_angle_mm": np_ * 1000, "plant_base_new_angle_deg": na,
                    "tags_seen": reg.calibration.plant.tag_ids_seen,
                    "tag_detections": reg.calibration.plant.detections_used,
                    "registration_s": t3 - t2})
    return row


def run(station_cfg: dict, *, presets=PRESETS, seed: int = 0, poses: int = 10,
        angles=DEFAULT_ANGLES, json_path: Path | None = None) -> dict:
    rows = [run_one(station_cfg, p, seed + i, poses, angles) for i, p in enumerate(presets)]

    def col(k):
        return np.array([r[k] for r in rows], float)

    figures = {
        "per_preset": rows,
        "hand_eye_worst_mm": float(col("hand_eye_mm").max()),
        "hand_eye_worst_deg": float(col("hand_eye_deg").max()),
        "hand_eye_median_mm": float(np.median(col("hand_eye_mm"))),
        "hand_eye_median_deg": float(np.median(col("hand_eye_deg"))),
        "plant_base_worst_mm": float(col("plant_base_mm").max()),
        "plant_base_worst_deg": float(col("plant_base_deg").max()),
        "plant_base_median_mm": float(np.median(col("plant_base_mm"))),
        "plant_base_median_deg": float(np.median(col("plant_base_deg"))),
        "targets": TARGETS,
        "meets_hand_eye_target": bool(col("hand_eye_mm").max() <= TARGETS["hand_eye_mm"]
                                      and col("hand_eye_deg").max() <= TARGETS["hand_eye_deg"]),
    }
    table = [(f"{r['preset']} hand-eye",
              f"{r['hand_eye_mm']:.3f} mm  {r['hand_eye_deg']:.4f}°  "
              f"({r['poses_seen']}/{r['poses_planned']} views, {r['hand_eye_rms_px']:.3f} px; "
              f"closed form {r['closed_form_mm']:.2f} mm {r['closed_form_deg']:.3f}°; "
              f"{r['hand_eye_s']:.0f} s)") for r in rows]
    table += [(f"{r['preset']} plant in base",
               f"{r['plant_base_mm']:.3f} mm  {r['plant_base_deg']:.4f}°  "
               f"(new angle {r['plant_base_new_angle_mm']:.3f} mm "
               f"{r['plant_base_new_angle_deg']:.4f}°; in camera {r['plant_cam_mm']:.3f} mm "
               f"{r['plant_cam_deg']:.4f}°)") for r in rows]
    table += [("hand-eye worst", f"{figures['hand_eye_worst_mm']:.3f} mm  "
                                 f"{figures['hand_eye_worst_deg']:.4f}°  (target ≤ 2 mm, 0.2°)"),
              ("plant in base worst", f"{figures['plant_base_worst_mm']:.3f} mm  "
                                      f"{figures['plant_base_worst_deg']:.4f}°")]
    print(format_table(table, "Registration vs simulator truth (inspection site)"))
    settings = {"presets": list(presets), "seed": seed, "poses": poses,
                "angles_deg": [round(float(np.degrees(a)), 3) for a in angles],
                "sensor_noise": "on (station file)", "board_mount_error": "1 mm / 0.5° (seeded)"}
    return write_json(json_path, "registration", settings, figures)


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("registration",
                            help="hand-eye calibration and plant registration vs truth")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.add_argument("--presets", nargs="+", default=list(PRESETS))
    b.add_argument("--poses", type=int, default=10, help="board views for the hand-eye fit")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--stops", type=int, default=len(DEFAULT_ANGLES),
                   help="plate angles (evenly spaced) for the plant registration")
    b.set_defaults(func=lambda a: run(load_station_cfg(a.station), presets=a.presets,
                                      seed=a.seed, poses=a.poses, json_path=a.json,
                                      angles=tuple(2 * np.pi * k / a.stops
                                                   for k in range(a.stops))) and 0)
