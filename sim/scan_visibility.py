"""How much of each true leaf a simulated scan shows: evaluation only (ground truth).

Why: a reconstruction can only hold what the scan's images show.  A leaf that no view shows
with more than a few pixels (a 1 cm leaf deep in the canopy) has no Gaussians to segment, so
the reconstruction rows of Table II are bounded by the leaves the scan saw; the benchmark
reports that bound beside them instead of leaving it to be guessed.
"""

from __future__ import annotations

import numpy as np

SEEN_PX = 20  # pixels of the leaf in one view (≈ 4 × 5 px at 640×360: a few Gaussians' worth)


def leaf_pixels(station, stops: int = 24) -> dict[int, np.ndarray]:
    """True leaf id → pixels of it in each scan view (``stops`` × eyes), from the simulator's
    per-pixel component ids, the turntable turned as a scan turns it."""
    world = station.world
    lids = [lf.leaf_id for lf in world.plant.leaves]
    px: dict[int, list[int]] = {lid: [] for lid in lids}
    for k in range(stops):
        station.scan_turntable.rotate_to(2 * np.pi * k / stops)
        for cam in station.stereo_cameras:
            cam.capture()
        for eye in station.scan_eyes():
            u, n = np.unique(world.last_truth[eye.name].ids, return_counts=True)
            seen = dict(zip(u.tolist(), n.tolist(), strict=True))
            for lid in lids:
                px[lid].append(seen.get(lid, 0))
    return {lid: np.asarray(v) for lid, v in px.items()}


def seen_leaves(station_cfg: dict, plant: str, seed: int | None, stops: int = 24) -> dict:
    """The scan's view of ``plant``: how many true leaves some view shows with ≥ SEEN_PX
    pixels, and the ids (with their largest pixel count) of those none does."""
    from sim.station import build_sim_station

    station = build_sim_station(station_cfg, plant_name=plant, seed=seed, with_arm=False)
    with station:
        px = leaf_pixels(station, stops)
    unseen = {lid: int(v.max()) for lid, v in px.items() if v.max() < SEEN_PX}
    return {"views": int(stops * len(station.scan_eyes())), "seen_px": SEEN_PX,
            "leaves": len(px), "seen": len(px) - len(unseen),
            "unseen": [{"leaf_id": k, "max_px": v} for k, v in sorted(unseen.items())]}
