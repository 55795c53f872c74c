"""True view coverage on the simulated station, and an exact twin to predict it from.

Evaluation only (benches, tests): the same quantity as ``plans.coverage.predict_coverage`` —
visible hidden-side area / one-side leaf area — but on the simulator's true, deformed leaf (the
mechanics' hinge rotation), with the camera's exact pose and lens, cast against exactly the
scene the camera renders.  :func:`twin_from_plant` writes the plant's truth as a twin (blade
meshes, petioles and stems as centre lines, the pot) so prediction error can be told apart
from twin error.
"""

from __future__ import annotations

import numpy as np

from reconstruction.twin.model import Component, LeafShape, Polyline, PotCylinder, SurfaceMesh, Twin
from sim.plants.model import ComponentKind, Mesh, Plant
from sim.render.camera import PinholeCamera
from sim.world import SimWorld

SIDES = ("underside", "top")
SAMPLE_SPACING = 1.0e-3  # m between blade samples
SELF_TOL = 1.0e-3  # m: a first hit this close before a sample is the sample itself


def _pinhole(camera) -> PinholeCamera:
    cam = getattr(camera, "camera", camera)  # a SimCamera carries its PinholeCamera
    if not isinstance(cam, PinholeCamera):
        raise TypeError(f"expected a SimCamera or PinholeCamera, got {type(camera).__name__}")
    return cam


def T_cam_plant_true(world: SimWorld, camera) -> np.ndarray:
    """The plant in the camera's frame, exactly (what registration estimates)."""
    return np.linalg.inv(_pinhole(camera).T_world_cam) @ world.T_world_plant()


def _samples(mesh: Mesh, spacing: float):
    """Blade sample points, their top normals and area weights (faces subdivided n×n)."""
    tri = mesh.triangles()
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cr = np.cross(e1, e2)
    area = 0.5 * np.linalg.norm(cr, axis=1)
    nrm = cr / np.maximum(2 * area, 1e-30)[:, None]  # CCW seen from the top: the top normal
    n_sub = np.clip(np.ceil(np.sqrt(2 * area) / spacing), 1, 16).astype(int)
    P, N, Wt = [], [], []
    for n in np.unique(n_sub):
        f = np.nonzero(n_sub == n)[0]
        ab = [((3 * i + 1) / (3 * n), (3 * j + 1) / (3 * n)) for i in range(n)
              for j in range(n - i)]
        ab += [((3 * i + 2) / (3 * n), (3 * j + 2) / (3 * n)) for i in range(n - 1)
               for j in range(n - 1 - i)]
        ab = np.asarray(ab)
        p = tri[f, 0][:, None] + ab[None, :, :1] * e1[f][:, None] + ab[None, :, 1:] * e2[f][:, None]
        P.append(p.reshape(-1, 3))
        N.append(np.repeat(nrm[f], len(ab), axis=0))
        Wt.append(np.repeat(area[f] / len(ab), len(ab)))
    return np.concatenate(P), np.concatenate(N), np.concatenate(Wt)


def true_visibility(world: SimWorld, camera, leaf_id: int, side: str,
                    spacing: float = SAMPLE_SPACING):
    """Per blade sample (world frame): points, area weights and whether the hidden ``side``
    shows there in the image, unoccluded."""
    if side not in SIDES:
        raise ValueError(f"side must be one of {SIDES}, got {side!r}")
    cam = _pinhole(camera)
    comp = next((c for c in world.plant_components() if c.id == leaf_id), None)
    if comp is None or comp.kind != ComponentKind.LEAF:
        raise ValueError(f"the simulated plant has no leaf blade {leaf_id}")
    T_wp = world.T_world_plant()
    P, N, w = _samples(comp.mesh.transformed(T_wp), spacing)
    C = cam.center
    to_cam = C - P
    dist = np.linalg.norm(to_cam, axis=1)
    dot = np.einsum("ij,ij->i", N, to_cam)
    facing = dot < 0 if side == "underside" else dot > 0
    uv = cam.project(P)
    z = cam.to_camera(P)[:, 2]
    H, W = cam.height, cam.width
    inside = (z > 1e-3) & np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= -0.5) \
        & (uv[:, 0] < W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < H - 0.5)
    idx = np.nonzero(facing & inside)[0]
    vis = np.zeros(len(P), bool)
    if len(idx):
        # the lens model folds back far outside the field: keep points whose pixel's own ray
        # points at them (within two pixels)
        px = np.clip(np.rint(uv[idx]).astype(int), 0, [W - 1, H - 1])
        ray = cam.pixel_rays()[px[:, 1], px[:, 0]].astype(np.float64)
        d = -to_cam[idx] / dist[idx, None]
        ok = np.einsum("ij,ij->i", ray, d) > np.cos(2.5 / min(cam.intrinsics.fx,
                                                               cam.intrinsics.fy))
        idx = idx[ok]
        prim, t, _, _ = world.scene(world.plant_site).cast(np.broadcast_to(C, (len(idx), 3)),
                                                            d[ok])
        vis[idx[(prim < 0) | (t >= dist[idx] - SELF_TOL)]] = True
    return P, w, vis


def true_coverage(world: SimWorld, camera, leaf_id: int, side: str) -> float:
    """Visible hidden-side area of the true (deformed) leaf / its one-side area."""
    _, w, vis = true_visibility(world, camera, leaf_id, side)
    return float(w[vis].sum() / world.plant.leaf(leaf_id).area)


# ----------------------------------------------------------------------------------------
# The exact twin
# ----------------------------------------------------------------------------------------


def _tube_centreline(mesh: Mesh) -> Polyline:
    """Centre line and radius of a ``sim.plants.tubes.tube`` mesh (rings of sides+1 vertices
    with a duplicated seam, then the two cap centres)."""
    nv, nf = len(mesh.vertices), len(mesh.faces)
    n_rings = nv - 2 - nf // 2
    sides = nf // 2 // max(n_rings, 1)
    if n_rings < 2 or sides < 3 or n_rings * (sides + 1) + 2 != nv:
        raise ValueError("not a tube mesh: cannot read its centre line")
    rings = mesh.vertices[: n_rings * (sides + 1)].reshape(n_rings, sides + 1, 3)[:, :sides]
    c = rings.mean(axis=1)
    r = np.linalg.norm(rings - c[:, None], axis=2).mean(axis=1)
    return Polyline(c, r)


def twin_from_plant(plant: Plant) -> Twin:
    """The plant's truth as a twin (component ids = the simulator's): what a perfect scan and
    segmentation would give.  Petioles are side stems, each the parent of its blade."""
    comps = []
    for c in plant.components:
        if c.kind == ComponentKind.POT:
            p = plant.pot
            comps.append(Component(c.id, "pot", np.array([0, 0, p.height / 2]),
                                   np.array([0, 0, 1.0]), c.mesh.vertices, len(c.mesh.vertices),
                                   cylinder=PotCylinder(p.radius_bottom, p.radius_top, p.height)))
        elif c.kind in (ComponentKind.MAIN_STEM, ComponentKind.SIDE_STEM, ComponentKind.PETIOLE):
            pl = _tube_centreline(c.mesh)
            d = pl.points[-1] - pl.points[0]
            cls = "main_stem" if c.kind == ComponentKind.MAIN_STEM else "side_stem"
            comps.append(Component(c.id, cls, pl.points.mean(0), d / np.linalg.norm(d),
                                   c.mesh.vertices, len(c.mesh.vertices), base=pl.points[0].copy(),
                                   polyline=pl))
    for lf in plant.leaves:
        m = plant.component(lf.leaf_id).mesh
        shape = LeafShape(lf.length, lf.width, lf.area, lf.height, "truth")
        comps.append(Component(lf.leaf_id, "leaf_top", lf.centroid.copy(),
                               lf.principal_axis.copy(), m.vertices, len(m.vertices), shape=shape,
                               normal=lf.normal.copy(), base=lf.blade_base.copy(),
                               mesh=SurfaceMesh(m.vertices.copy(), m.faces.copy()),
                               parent=lf.petiole_id))
    return Twin(comps, np.zeros(0, np.int64), np.eye(4), "pot", "m", "z", input_kind="truth",
                detector="truth", notes=["exact twin from the simulator's plant (evaluation)"])


# ----------------------------------------------------------------------------------------
# Moving a leaf the way the tool does (evaluation scenes)
# ----------------------------------------------------------------------------------------


def _mechanics(world: SimWorld):
    if world.mechanics is None:
        from sim.mechanics import LeafMechanics

        world.mechanics = LeafMechanics(world.plant)
    return world.mechanics


def tool_stroke(world: SimWorld, leaf_id: int, side: str, distance: float, *,
                offset: float = 0.0, gap: float = 0.008, step: float = 0.0015) -> dict:
    """Lift (``side="underside"``: ring below, moving up) or push (``"top"``: ring above,
    moving down) leaf ``leaf_id`` through the leaf mechanics by ``distance`` m of travel past
    first touch, the ring kept parallel to the blade (the paper's φ, here following the leaf's
    true deflection), its centre ``offset`` m from the blade centroid toward the blade base.
    Returns the stroke in the plant frame and what the mechanics did."""
    if side not in SIDES:
        raise ValueError(f"side must be one of {SIDES}, got {side!r}")
    mech = _mechanics(world)
    lf = world.plant.leaf(leaf_id)
    n = lf.normal / np.linalg.norm(lf.normal)
    sgn = 1.0 if side == "underside" else -1.0
    rt = mech.params.tube_radius
    x_in = -(lf.centroid[:2]) / max(np.linalg.norm(lf.centroid[:2]), 1e-9)
    x0 = np.r_[x_in, 0.0]
    x0 = x0 - n * (x0 @ n)
    if np.linalg.norm(x0) < 1e-6:
        x0 = np.cross(n, [0.0, 1.0, 0.0])
    x0 /= np.linalg.norm(x0)
    R0 = np.column_stack([x0, np.cross(n, x0), n])  # handle (−x) points away from the stem
    u = lf.principal_axis - n * (lf.principal_axis @ n)
    start = lf.centroid - offset * u / max(np.linalg.norm(u), 1e-9)
    c0 = start - sgn * n * (gap + rt)
    travel = sgn * np.array([0.0, 0.0, 1.0]) * (distance + gap)
    steps = max(2, int(np.ceil(np.linalg.norm(travel) / step)))
    t0 = mech.events[-1].t + 1.0 if mech.events else 0.0
    T = np.eye(4)
    path = []
    for k in range(steps + 1):
        T[:3, :3] = mech.leaf_transform(leaf_id)[:3, :3] @ R0
        T[:3, 3] = c0 + travel * (k / steps)
        state = mech.step(T.copy(), t0 + 0.004 * k)
        if k % 4 == 0 or k == steps:
            path.append(T.copy())
    return {"leaf_id": leaf_id, "side": side, "T_plant_tcp": T.copy(), "tcp_path": path,
            "contact_start": start,
            "contact_end": T[:3, 3] + sgn * rt * T[:3, 2],
            "deflection": mech.deflection(leaf_id), "broken": mech.is_broken(leaf_id),
            "events": [e for e in mech.events if e.leaf_id == leaf_id and e.kind in
                       ("slip", "break")], "deflections": dict(state.deflections)}


def release(world: SimWorld) -> None:
    """Every leaf back to rest (the tool withdrawn)."""
    if world.mechanics is not None:
        world.mechanics.reset()


# ----------------------------------------------------------------------------------------
# Measured against true coverage (issue 7 must-show: within 0.05 on average)
# ----------------------------------------------------------------------------------------

STROKES = ((0.25, 0.35), (0.0, 0.35), (0.25, 0.2), (0.45, 0.3))  # (offset, travel) / length


def perturb_pose(T: np.ndarray, rng: np.random.Generator, trans: float = 0.002,
                 rot: float = np.radians(0.5)) -> np.ndarray:
    """``T`` moved by ``trans`` m and turned by ``rot`` rad in random directions
    (registration error)."""
    import cv2

    a = rng.normal(size=3)
    R, _ = cv2.Rodrigues(a / np.linalg.norm(a) * rot)
    t = rng.normal(size=3)
    D = np.eye(4)
    D[:3, :3], D[:3, 3] = R, t / np.linalg.norm(t) * trans
    return T @ D


def align_leaf(world: SimWorld, camera, leaf_id: int, site: str = "inspection") -> float:
    """Turn the plate so the leaf points at the camera (the paper's rotation alignment, from
    the truth: a lift then turns the underside, a push the top, toward the camera)."""
    lf = world.plant.leaf(leaf_id)
    d = lf.centroid[:2] - lf.attachment[:2]
    if np.linalg.norm(d) < 1e-6:
        d = lf.principal_axis[:2]
    R_tp = world.T_turntable_plant[:3, :3]
    dt = R_tp[:2, :2] @ d
    z = -_pinhole(camera).T_world_cam[:3, 2][:2]
    angle = float(np.arctan2(z[1], z[0]) - np.arctan2(dt[1], dt[0]))
    world.set_turntable_angle(site, angle)
    return angle


def evaluate_measurement(station, leaf_ids=None, *, min_length: float = 0.05, seed: int = 0,
                         registration_noise: bool = True, strokes=STROKES) -> list[dict]:
    """Per leaf: lift/push it with the mechanics, render before/after with the inspection
    camera, predict from the exact twin (with registration noise), measure from the images,
    and compare with the truth.  ``station`` is a ``build_sim_station`` result."""
    from plans.coverage import (
        leaf_hinge,
        leaf_motion_from_tool,
        predict_coverage,
        pushed_leaves,
        ring_tool_points,
    )
    from plans.coverage_image import measure_coverage

    world, cam = station.world, station.inspection_camera
    if world.plant_site != "inspection":
        world.move_plant("inspection")
    twin = twin_from_plant(world.plant)
    rows = []
    leaves = [lf for lf in world.plant.leaves if lf.length >= min_length
              and (leaf_ids is None or lf.leaf_id in leaf_ids)]
    for lf in leaves:
        lid = lf.leaf_id
        release(world)
        align_leaf(world, cam, lid)
        rest = {s: true_coverage(world, cam, lid, s) for s in SIDES}
        side = min(rest, key=rest.get)
        T = T_cam_plant_true(world, cam)
        T_est = perturb_pose(T, np.random.default_rng((seed, lid, 2))) \
            if registration_noise else T
        before = world.render("inspection", cam.name, cam.camera, 1.0,
                              np.random.default_rng((seed, lid, 0))).rgb
        for off, dist in strokes:
            release(world)
            s = tool_stroke(world, lid, side, dist * lf.length, offset=off * lf.length)
            if not s["broken"]:
                break
        after = world.render("inspection", cam.name, cam.camera, 1.0,
                             np.random.default_rng((seed, lid, 1))).rgb
        truth = true_coverage(world, cam, lid, side)
        leaf = twin.component(lid)
        motion = leaf_motion_from_tool(leaf, s["contact_start"], s["contact_end"],
                                       hinge=leaf_hinge(twin, leaf))
        moved = pushed_leaves(twin, lid, motion,
                              tool_sweep_W=[ring_tool_points(Tk) for Tk in s["tcp_path"]])
        pred = predict_coverage(twin, lid, motion, T_est, cam.intrinsics, side, moved=moved)
        m2 = measure_coverage(after, pred, image_before=before)
        m1 = measure_coverage(after, pred)
        rows.append(dict(plant=world.plant.name, leaf_id=lid, side=side, rest=rest[side],
                         truth=truth, predicted=pred.coverage, measured=m2.coverage,
                         measured_after_only=m1.coverage,
                         deflection_deg=float(np.degrees(s["deflection"])),
                         events=[e.kind for e in s["events"]], broken=s["broken"],
                         notes=m2.notes))
        release(world)
    return rows


def summarize(rows: list[dict]) -> dict:
    """Mean, median and worst |measured − truth|, over all leaves and over those that moved."""
    e = np.array([abs(r["measured"] - r["truth"]) for r in rows])
    moved = np.array([r["events"] != ["slip"] for r in rows], bool)
    if not len(e):
        return {"leaves": 0}
    return {"leaves": len(e), "moved": int(moved.sum()), "mean": float(e.mean()),
            "median": float(np.median(e)), "max": float(e.max()),
            "mean_moved": float(e[moved].mean()) if moved.any() else float("nan"),
            "mean_predicted": float(np.mean([abs(r["predicted"] - r["truth"]) for r in rows])),
            "mean_after_only": float(np.mean([abs(r["measured_after_only"] - r["truth"])
                                              for r in rows]))}


def main(argv=None) -> None:
    """``python -m sim.coverage_truth [--seed S] PRESET ...``: measured vs true coverage."""
    import argparse

    import yaml

    from drivers.config_files import config_path
    from sim.station import build_sim_station

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("presets", nargs="*", default=["pepper-1"])
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    cfg = yaml.safe_load(config_path("station.sim.yaml").read_text())
    every = []
    for name in a.presets:
        rows = evaluate_measurement(build_sim_station(cfg, plant_name=name, with_arm=False),
                                    seed=a.seed)
        every += rows
        s = summarize(rows)
        print(f"{name:16s} leaves {s['leaves']:3d} moved {s['moved']:3d}  |measured − true| "
              f"mean {s['mean']:.3f} (moved {s['mean_moved']:.3f}) median {s['median']:.3f} "
              f"max {s['max']:.3f}   |predicted − true| {s['mean_predicted']:.3f}   "
              f"after-only {s['mean_after_only']:.3f}", flush=True)
    s = summarize(every)
    print(f"{'all':16s} leaves {s['leaves']:3d} moved {s['moved']:3d}  mean {s['mean']:.3f} "
          f"(moved {s['mean_moved']:.3f}) median {s['median']:.3f}")


if __name__ == "__main__":
    main()
