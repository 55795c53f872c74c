"""How much of each true leaf a scan shows: the bound the reconstruction rows are read against."""

import numpy as np

from sim.scan_visibility import SEEN_PX, leaf_pixels, seen_leaves
from sim.station import build_sim_station
from station.station_file import load_station_file


def test_leaf_pixels_count_each_leaf_in_each_view_and_tiny_leaves_go_unseen():
    cfg = load_station_file().data
    st = build_sim_station(cfg, plant_name="pepper-2", seed=0, with_arm=False)
    with st:
        px = leaf_pixels(st, stops=2)
        ids = st.world.last_truth[st.scan_eyes()[-1].name].ids  # the last view's id image
    plant = st.world.plant
    assert sorted(px) == sorted(lf.leaf_id for lf in plant.leaves)
    assert all(len(v) == 2 * len(st.scan_eyes()) for v in px.values())
    for lid, v in px.items():
        assert v[-1] == int((ids == lid).sum())
    big = max(plant.leaves, key=lambda lf: lf.area)
    assert px[big.leaf_id].max() > 50 * SEEN_PX
    # a 1 cm leaf deep in the canopy is a few pixels at most in any view
    tiny = [lf.leaf_id for lf in plant.leaves if lf.length < 0.015]
    assert tiny and all(px[lid].max() < SEEN_PX for lid in tiny)

    s = seen_leaves(cfg, "pepper-2", 0, stops=2)
    assert s["leaves"] == len(plant.leaves) and s["views"] == 8
    assert s["seen"] + len(s["unseen"]) == s["leaves"]
    assert {u["leaf_id"] for u in s["unseen"]} == {k for k, v in px.items()
                                                  if v.max() < SEEN_PX}
    assert all(u["max_px"] == int(px[u["leaf_id"]].max()) for u in s["unseen"])
    assert np.isin(tiny, [u["leaf_id"] for u in s["unseen"]]).all()
