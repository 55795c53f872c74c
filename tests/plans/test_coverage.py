"""View coverage from the twin: leaf motion, ray-cast prediction, occluders, masks, pushes."""

import numpy as np
import pytest

from drivers.interfaces import CameraIntrinsics
from plans.coverage import (
    TOOL_ID,
    LeafMotion,
    leaf_hinge,
    leaf_motion_from_tool,
    predict_coverage,
    pushed_leaves,
    ring_tool_parts,
    ring_tool_points,
    rotation_about,
)
from reconstruction.twin.model import Component, Polyline, PotCylinder, SurfaceMesh, Twin

INTR = CameraIntrinsics(640, 480, 500.0, 500.0, 320.0, 240.0, (0.05, -0.1, 0.0, 0.0, 0.02))


def cam_pose(eye=(0.0, -0.5, 0.2)) -> np.ndarray:
    """T_cam_plant of a camera at ``eye`` looking along +y of the plant (OpenCV axes)."""
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    T[:3, 3] = eye
    return np.linalg.inv(T)


def square(centre, e1, e2, size=0.06, n=7):
    """Vertices and faces of a flat square spanned by unit e1, e2 around ``centre``."""
    s = np.linspace(-size / 2, size / 2, n)
    A, B = np.meshgrid(s, s)
    V = np.asarray(centre) + A.reshape(-1, 1) * np.asarray(e1) + B.reshape(-1, 1) * np.asarray(e2)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    F = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return V, F


def leaf(cid, centre, normal, base, e1, e2, parent=None, size=0.06):
    V, F = square(centre, e1, e2, size)
    d = np.asarray(centre, float) - base
    return Component(cid, "leaf_top", np.asarray(centre, float), d / np.linalg.norm(d), V, len(V),
                     normal=np.asarray(normal, float), base=np.asarray(base, float),
                     mesh=SurfaceMesh(V, F), parent=parent)


def stem(cid, points, radius=0.005, cls="side_stem"):
    P = np.asarray(points, float)
    return Component(cid, cls, P.mean(0), (P[-1] - P[0]) / np.linalg.norm(P[-1] - P[0]), P,
                     len(P), base=P[0], polyline=Polyline(P, np.full(len(P), radius)))


def pot():
    return Component(1, "pot", np.array([0, 0, 0.05]), np.array([0, 0, 1.0]), np.zeros((0, 3)), 0,
                     cylinder=PotCylinder(0.05, 0.06, 0.1))


def twin_of(*comps):
    return Twin(list(comps), np.zeros(0, np.int64), np.eye(4), "pot", "m", "z")


def facing_leaf(cid=10):
    """A vertical 6 cm square at y = 0 whose top faces the camera, hinged at its lower edge."""
    return leaf(cid, (0.0, 0.0, 0.2), (0, -1.0, 0), np.array([0.0, 0.0, 0.17]), (1, 0, 0),
                (0, 0, 1))


def test_leaf_motion_turns_about_the_hinge():
    m = LeafMotion(np.array([0.1, 0.2, 0.3]), np.array([0, 0, 2.0]), np.pi / 2)
    T = m.transform()
    assert np.allclose(T @ [0.1, 0.2, 0.3, 1], [0.1, 0.2, 0.3, 1])
    assert np.allclose(T @ [0.2, 0.2, 0.3, 1], [0.1, 0.3, 0.3, 1])
    assert np.allclose(m.axis, [0, 0, 1])
    back = LeafMotion.from_json(m.to_json())
    assert np.allclose(back.transform(), T)
    with pytest.raises(ValueError, match="no direction"):
        LeafMotion(np.zeros(3), np.zeros(3), 0.1)


def test_motion_from_tool_makes_the_contact_follow_the_ring():
    lf = leaf(10, (0.05, 0, 0.2), (0, 0, 1.0), np.array([0.0, 0, 0.2]), (1, 0, 0), (0, 1, 0))
    start, end = np.array([0.05, 0, 0.2]), np.array([0.05, 0, 0.25])
    m = leaf_motion_from_tool(lf, start, end)
    assert m.angle == pytest.approx(np.pi / 4)
    assert abs(m.axis @ [1, 0, 0]) < 1e-9 and abs(m.axis @ [0, 0, 1]) < 1e-9
    p = (m.transform() @ np.r_[start, 1])[:3]
    ray = (end - lf.base) / np.linalg.norm(end - lf.base)
    assert np.allclose((p - lf.base) / np.linalg.norm(p - lf.base), ray)  # through the ring
    assert leaf_motion_from_tool(lf, start, start).angle == 0.0
    with pytest.raises(ValueError, match="on the hinge"):
        leaf_motion_from_tool(lf, lf.base, end)


def test_hinge_is_the_petiole_start_when_the_twin_has_one():
    lf = facing_leaf()
    lf.parent = 5
    pet = stem(5, [[0, 0.02, 0.12], [0, 0.01, 0.15], [0, 0.0, 0.168]], 0.002)
    assert np.allclose(leaf_hinge(twin_of(pet, lf), lf), [0, 0.02, 0.12])
    far = stem(5, [[0, 0.2, 0.12], [0, 0.1, 0.1]], 0.002)  # ends nowhere near the blade
    assert np.allclose(leaf_hinge(twin_of(far, lf), lf), lf.base)


def test_top_side_facing_the_camera_is_all_visible_and_the_underside_not():
    tw = twin_of(pot(), facing_leaf())
    T = cam_pose()
    top = predict_coverage(tw, 10, None, T, INTR, "top")
    under = predict_coverage(tw, 10, None, T, INTR, "underside")
    assert top.coverage == pytest.approx(1.0, abs=1e-6)
    assert under.coverage == 0.0 and not under.visible_mask.any()
    assert top.leaf_area == pytest.approx(0.0036, rel=1e-6)
    # the masks render the same thing: the leaf's pixels, their areas sum to the visible area
    assert top.visible_mask.sum() == top.leaf_mask.sum() > 1000
    assert top.pixel_area.sum() == pytest.approx(top.leaf_area, rel=1e-6)
    # 6 cm at 0.5 m with f = 500 px: about 60 px a side
    assert 0.8 * 60**2 < top.leaf_mask.sum() < 1.25 * 60**2


def test_turning_the_leaf_over_reveals_the_underside():
    lf = facing_leaf()
    tw = twin_of(pot(), lf)
    m = LeafMotion(lf.base, np.array([1.0, 0, 0]), np.pi)  # folded down about its lower edge
    under = predict_coverage(tw, 10, m, cam_pose(), INTR, "underside")
    assert under.coverage == pytest.approx(1.0, abs=1e-6)
    assert under.rest_coverage == 0.0  # at rest the underside faces away
    assert under.rest_leaf_mask.any() and not (under.rest_leaf_mask & under.leaf_mask).any()
    assert under.repredict(0.0).coverage == 0.0


def test_a_stem_in_front_hides_its_strip_and_is_named():
    # a 1 cm thick vertical stem 40 cm from the camera shadows ~1.25 cm of the 6 cm leaf
    st = stem(3, [[0, -0.1, 0.1], [0, -0.1, 0.3]], 0.005, "main_stem")
    tw = twin_of(pot(), st, facing_leaf())
    p = predict_coverage(tw, 10, None, cam_pose(), INTR, "top")
    hidden = 0.0125 / 0.06
    assert p.coverage == pytest.approx(1 - hidden, abs=0.03)
    assert set(p.occluders) == {3}
    assert p.occluders[3] == pytest.approx(hidden, abs=0.03)
    assert p.visible_mask.sum() < p.leaf_mask.sum() + 1


def test_the_tool_occludes_when_given():
    tw = twin_of(pot(), facing_leaf())
    rod = [(np.array([-0.1, -0.05, 0.2]), np.array([0.1, -0.05, 0.2]), 0.006)]
    p = predict_coverage(tw, 10, None, cam_pose(), INTR, "top", tool_parts_W=rod)
    assert 0.7 < p.coverage < 0.85 and TOOL_ID in p.occluders
    T = np.eye(4)
    T[:3, 3] = [0, -0.05, 0.2]
    parts = ring_tool_parts(T, segments=16)
    assert len(parts) == 17 and all(len(x) == 4 for x in parts)
    ring = predict_coverage(tw, 10, None, cam_pose(), INTR, "top", tool_parts_W=parts)
    assert 0.0 < ring.occluders[TOOL_ID] < 0.5


def test_the_tool_mask_is_where_the_tool_is_seen_first():
    tw = twin_of(pot(), facing_leaf())
    # a 12 mm rod across the leaf 5 cm in front of it, reaching 10 cm past it on both sides
    rod = [(np.array([-0.1, -0.05, 0.2]), np.array([0.1, -0.05, 0.2]), 0.006)]
    p = predict_coverage(tw, 10, None, cam_pose(), INTR, "top", tool_parts_W=rod)
    t = p.tool_mask
    assert t is not None and not (t & p.visible_mask).any()
    # 0.2 m long at 0.45 m with f = 500 px: ~220 px wide (beyond the leaf), ~13 px tall
    cols, rows = np.nonzero(t.any(0))[0], np.nonzero(t.any(1))[0]
    assert 200 < cols.max() - cols.min() < 240 and 10 < len(rows) < 17
    assert (t & p.leaf_mask).sum() == 0 and (t & ~p.leaf_mask).sum() > 2000
    # behind the leaf it is seen only beside it
    back = [(np.array([-0.1, 0.05, 0.2]), np.array([0.1, 0.05, 0.2]), 0.006)]
    b = predict_coverage(tw, 10, None, cam_pose(), INTR, "top", tool_parts_W=back)
    leaf_cols = np.nonzero(b.leaf_mask.any(0))[0]
    assert b.tool_mask.any() and not b.tool_mask[:, leaf_cols.min() + 2:leaf_cols.max() - 2].any()
    assert predict_coverage(tw, 10, None, cam_pose(), INTR, "top").tool_mask is None


def test_a_leaf_out_of_view_has_no_coverage():
    lf = leaf(10, (0.9, 0.0, 0.2), (0, -1.0, 0), np.array([0.9, 0, 0.17]), (1, 0, 0), (0, 0, 1))
    p = predict_coverage(twin_of(pot(), lf), 10, None, cam_pose(), INTR, "top")
    assert p.coverage == 0.0 and p.in_image == 0.0 and p.facing == pytest.approx(1.0)
    assert not p.leaf_mask.any()


def test_bad_input_is_refused():
    tw = twin_of(pot(), facing_leaf())
    with pytest.raises(ValueError, match="side"):
        predict_coverage(tw, 10, None, cam_pose(), INTR, "bottom")
    with pytest.raises(ValueError, match="not a leaf"):
        predict_coverage(tw, 1, None, cam_pose(), INTR, "top")
    with pytest.raises(ValueError, match="rigid"):
        predict_coverage(tw, 10, None, np.ones((4, 4)), INTR, "top")
    with pytest.raises(KeyError):
        predict_coverage(tw, 99, None, cam_pose(), INTR, "top")


def test_the_moving_leaf_pushes_the_leaf_above_it():
    # two horizontal leaves from one stem, 1.5 cm apart: lifting the lower one raises the upper
    lo = leaf(10, (0.05, 0, 0.20), (0, 0, 1.0), np.array([0.02, 0, 0.20]), (1, 0, 0), (0, 1, 0))
    hi = leaf(11, (0.05, 0, 0.215), (0, 0, 1.0), np.array([0.02, 0, 0.215]), (1, 0, 0),
              (0, 1, 0))
    far = leaf(12, (-0.1, 0, 0.215), (0, 0, 1.0), np.array([-0.02, 0, 0.215]), (-1, 0, 0),
               (0, 1, 0))
    tw = twin_of(pot(), lo, hi, far)
    m = leaf_motion_from_tool(lo, [0.05, 0, 0.2], [0.05, 0, 0.24])
    pushed = pushed_leaves(tw, 10, m)
    assert set(pushed) == {11}
    assert pushed[11].angle > 0  # lifted (the lift axis turns the tip up)
    tip = (pushed[11].transform() @ [0.08, 0, 0.215, 1])[:3]
    tip_lo = (m.transform() @ [0.08, 0, 0.20, 1])[:3]
    assert tip[2] > tip_lo[2]  # the upper leaf stays above the lower one
    assert pushed_leaves(tw, 10, LeafMotion(m.hinge, m.axis, -m.angle)) == {}  # pushed down: free
    # the ring reaching the upper leaf pushes it too, even when the lower leaf does not move
    sweep = []
    for z in np.linspace(0.207, 0.23, 8):
        T = np.eye(4)
        T[:3, 3] = [0.05, 0.0, z]
        sweep.append(ring_tool_points(T))
    still = LeafMotion(m.hinge, m.axis, 0.0)
    assert 11 in pushed_leaves(tw, 10, still, tool_sweep_W=sweep)


def test_rotation_about_matches_rodrigues():
    R = rotation_about(np.array([0, 0, 1.0]), np.pi / 2)
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])
