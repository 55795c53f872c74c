"""Leaf mechanics under the ring tool, on small hand-made plants (flat elliptic blades)."""

import math

import numpy as np
import pytest

from sim.mechanics import LeafMechanics, MechanicsParams
from sim.plants.model import (
    Component,
    ComponentKind,
    LeafTruth,
    Material,
    Mesh,
    Plant,
    PotSpec,
)

PETIOLE, LENGTH, WIDTH = 0.03, 0.12, 0.05  # blade from r = 0.03 to 0.15 m off the stem
TUBE, RC = 0.004, 0.029  # tube radius, ring centre-line radius (defaults)


def _leaf(cid, z, azimuth=0.0, break_deg=75.0, width=WIDTH, curl=0.0, nu=25, nv=20):
    """Blade and petiole meshes and truth of a horizontal leaf hinged on the z axis.

    The blade is flat, or with ``curl`` > 0 its margins droop by up to ``curl`` metres.
    """
    u_dir = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    side = np.cross([0.0, 0.0, 1.0], u_dir)
    hinge = np.array([0.0, 0.0, z])
    base = hinge + PETIOLE * u_dir
    u = np.linspace(0.0, LENGTH, nu)
    v = np.linspace(-1.0, 1.0, nv)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    half = 0.5 * width * np.sqrt(np.clip(1 - (2 * uu / LENGTH - 1) ** 2, 0, 1))
    ww = vv * half
    droop = -curl * (2 * ww / width) ** 2
    verts = base + uu.reshape(-1, 1) * u_dir + ww.reshape(-1, 1) * side \
        + droop.reshape(-1, 1) * [0.0, 0.0, 1.0]
    faces = []
    for i in range(nu - 1):
        for j in range(nv - 1):
            a, b, c, d = i * nv + j, (i + 1) * nv + j, (i + 1) * nv + j + 1, i * nv + j + 1
            faces += [(a, b, c), (a, c, d)]
    blade = Mesh(verts, faces, np.stack([uu.ravel(), ww.ravel()], 1))
    pet = Mesh([hinge, base, base + [0, 0, 0.002]], [(0, 1, 2)])
    truth = LeafTruth(
        leaf_id=cid, index=0, petiole_id=cid + 1, attachment=hinge,
        hinge_axis=np.cross(u_dir, [0.0, 0.0, 1.0]), blade_base=base,
        centroid=blade.area_weighted_centroid(), normal=np.array([0.0, 0.0, 1.0]),
        principal_axis=u_dir, length=LENGTH, width=width, area=blade.area(), height=z,
        shape="elliptic", break_angle=math.radians(break_deg))
    comps = [Component(cid, ComponentKind.LEAF, f"leaf{cid}", blade, Material("leaf"), cid),
             Component(cid + 1, ComponentKind.PETIOLE, f"pet{cid}", pet, Material(), cid)]
    return comps, truth


def _plant(*leaves):
    comps, truths = [], []
    for i, kw in enumerate(leaves):
        c, t = _leaf(10 + 2 * i, **kw)
        comps += c
        truths.append(t)
    stem = Mesh([[0, 0, 0], [0.002, 0, 0], [0, 0, 0.3]], [(0, 1, 2)])
    comps.append(Component(1, ComponentKind.MAIN_STEM, "stem", stem, Material()))
    return Plant("test", "hand-made", 0, comps, truths, PotSpec(0.06, 0.07, 0.08, 0.01))


def _tool(centre, tilt=0.0):
    """Ring flat (normal +z) with its handle sideways (-y), tilted ``tilt`` rad about world x."""
    c, s = math.cos(tilt), math.sin(tilt)
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    T = np.eye(4)
    T[:3, :3] = Rx @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)  # TCP x = +y
    T[:3, 3] = centre
    return T


def _path(mech, start, end, t0=0.0, step=0.001, tilt=0.0):
    """Move the tool in straight steps of at most ``step`` metres; the states along the way."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    n = max(1, math.ceil(np.linalg.norm(end - start) / step))
    return [mech.step(_tool(start + (end - start) * k / n, tilt), t0 + k * 0.004)
            for k in range(n + 1)]


def _lift(mech, d, h, z=0.20, sign=1, steps_back=False):
    """Bring the ring's near side under (sign=1) or over (-1) the leaf at ``d``, move it by h."""
    x = d + RC
    start = [x, 0, z - sign * (TUBE + 0.006)]
    touch = [x, 0, z - sign * TUBE]
    end = [x, 0, z - sign * TUBE + sign * h]
    states = _path(mech, start, touch) + _path(mech, touch, end, t0=1.0)
    if steps_back:
        states += _path(mech, end, start, t0=2.0)
    return states


@pytest.mark.parametrize("h, d", [(0.01, 0.06), (0.02, 0.05)])
def test_lift_turns_leaf_by_atan_h_over_d(h, d):
    plant = _plant({"z": 0.20})
    mech = LeafMechanics(plant)
    states = _lift(mech, d, h)
    want = math.atan2(h, d)
    got = mech.deflection(10)
    assert got == pytest.approx(want, abs=math.radians(1.0))
    assert states[-1].contacts == [10] and states[-1].contact_names == ["leaf-10"]
    assert states[-1].forces[10] == pytest.approx(0.02 * got / math.hypot(d, h - TUBE), rel=0.05)
    assert states[-1].tool_force[2] < 0  # the leaf presses down on the tool
    assert not [e for e in mech.events if e.kind in ("slip", "break")]
    # the rigid rotation moves the tip up by r·sin δ; other components are left as they are
    tip = np.array([PETIOLE + LENGTH, 0, 0.20, 1.0])
    assert (mech.leaf_transform(10) @ tip)[2] == pytest.approx(0.2 + 0.15 * math.sin(got))
    moved = {c.id: c for c in mech.deformed_components()}
    assert moved[10].mesh.vertices[:, 2].max() == pytest.approx(0.2 + 0.15 * math.sin(got))
    assert moved[1] is plant.component(1) and moved[11].mesh is not plant.component(11).mesh


def test_push_from_above_lowers_and_leaf_springs_back():
    mech = LeafMechanics(_plant({"z": 0.20}))
    states = _lift(mech, 0.05, 0.02, sign=-1, steps_back=True)
    lowest = min(s.deflections[10] for s in states)
    assert lowest == pytest.approx(-math.atan2(0.02, 0.05), abs=math.radians(1.0))
    # on the way back the leaf follows the tool (springs back to the pusher) ...
    back = [s.deflections[10] for s in states if 2.0 < s.t]
    assert any(lowest / 2 < x < lowest / 4 for x in back)
    assert all(b >= a - 1e-12 for a, b in zip(back, back[1:], strict=False))
    # ... and is at rest, untouched, once the tool is gone
    assert mech.deflection(10) == 0.0 and states[-1].contacts == []
    kinds = [e.kind for e in mech.events]
    assert kinds == ["contact_start", "contact_end"]


def test_neighbour_above_is_lifted_far_leaf_is_not():
    # A at 0.20 along +x, B 2 cm above it in the way, C on the other side of the stem
    mech = LeafMechanics(_plant({"z": 0.20}, {"z": 0.22}, {"z": 0.20, "azimuth": math.pi}))
    st = _lift(mech, 0.05, 0.02)[-1]
    a, b, c = (st.deflections[i] for i in (10, 12, 14))
    assert a == pytest.approx(math.atan2(0.02, 0.05), abs=math.radians(1.0))
    # A's tip is 0.15·sin(a) above A's hinge, B must clear it: its angle from B's hinge
    tip_r = PETIOLE + LENGTH
    need = math.atan2(tip_r * math.sin(a) - 0.02, tip_r * math.cos(a))
    assert b >= need - math.radians(0.5) and b > math.radians(10)
    assert c == 0.0
    assert st.contacts == [10]  # the tool touches only A; B is moved by A
    # withdrawn, both spring back
    _path(mech, [0.079, 0, 0.216], [0.079, 0, 0.18], t0=3.0)
    assert mech.deflection(10) == 0.0 and mech.deflection(12) == 0.0


def test_lifting_past_break_angle_breaks_the_leaf():
    mech = LeafMechanics(_plant({"z": 0.20, "break_deg": 20.0}))
    states = _lift(mech, 0.05, 0.03, steps_back=True)
    breaks = [e for e in mech.events if e.kind == "break"]
    assert len(breaks) == 1 and breaks[0].leaf_id == 10
    assert math.radians(20.0) < breaks[0].angle < math.radians(21.0)
    assert 1.0 < breaks[0].t < 2.0
    assert mech.is_broken(10) and states[-1].broken == [10]
    # limp: it stays where the tool left it instead of springing back
    top = max(s.deflections[10] for s in states)
    assert mech.deflection(10) == pytest.approx(top) and top > math.radians(25)
    assert states[-1].forces == {}


def test_tilted_tool_makes_the_leaf_slip_off():
    mech = LeafMechanics(_plant({"z": 0.20}))
    x, tilt = 0.09, math.radians(60)
    top = RC * math.sin(tilt) + TUBE  # the tilted ring's highest point above its centre
    states = _path(mech, [x, 0, 0.20 - top - 0.006], [x, 0, 0.20 - top + 0.03], tilt=tilt)
    slips = [e for e in mech.events if e.kind == "slip"]
    assert len(slips) == 1 and slips[0].leaf_id == 10 and slips[0].reason == "angle"
    assert slips[0].angle > 0  # it was lifted a little first
    assert mech.deflection(10) == 0.0 and states[-1].contacts == []
    assert not mech.is_broken(10)


def test_parallel_tool_does_not_slip_but_a_small_slip_angle_does():
    _lift(mech := LeafMechanics(_plant({"z": 0.20})), 0.05, 0.02)
    assert mech.deflection(10) > 0.3
    strict = LeafMechanics(_plant({"z": 0.20}), MechanicsParams(slip_angle=math.radians(10)))
    _lift(strict, 0.05, 0.02)
    assert [e.kind for e in strict.events if e.kind == "slip"] == ["slip"]
    assert strict.deflection(10) == 0.0


def test_tool_in_free_space_changes_nothing():
    mech = LeafMechanics(_plant({"z": 0.20}, {"z": 0.22}))
    # from the side at leaf height, stopping 1 mm short of the blade's edge
    states = _path(mech, [0.09, -0.25, 0.20], [0.09, -(WIDTH / 2 + RC + TUBE + 0.001), 0.20])
    # and beneath the blade, 1 cm clear of it
    states += _path(mech, [0.09, -0.25, 0.20 - TUBE - 0.01], [0.09, 0.25, 0.20 - TUBE - 0.01])
    assert all(x == 0.0 for s in states for x in s.deflections.values())
    assert all(not s.contacts and not s.events for s in states)
    assert mech.events == []


def _scenario(mech):
    out = _lift(mech, 0.05, 0.025, steps_back=True)
    out += _path(mech, [0.09, 0, 0.15], [0.09, 0, 0.23], t0=5.0, tilt=math.radians(50))
    return [(s.t, tuple(sorted(s.deflections.items())), tuple(s.contacts)) for s in out]


def test_deterministic_and_reset():
    plant = _plant({"z": 0.20}, {"z": 0.22}, {"z": 0.20, "azimuth": math.pi})
    m1, m2 = LeafMechanics(plant), LeafMechanics(plant)
    r1 = _scenario(m1)
    assert r1 == _scenario(m2) and m1.events == m2.events
    assert any(x != 0 for _, dd, _ in r1 for _, x in dd)
    m1.reset()
    assert m1.events == [] and m1.deflection(10) == 0.0
    assert _scenario(m1) == r1 and m1.events == m2.events


def test_contact_at_the_tip_slips_off_the_edge():
    mech = LeafMechanics(_plant({"z": 0.20}))
    _lift(mech, PETIOLE + LENGTH - 0.002, 0.01)  # the ring's near side 2 mm inside the tip
    slips = [e for e in mech.events if e.kind == "slip"]
    assert [(e.leaf_id, e.reason) for e in slips] == [(10, "edge")]
    assert mech.deflection(10) == 0.0


def test_ring_wider_than_the_leaf_holds_it_by_both_margins():
    # margins curled 6 mm down: the ring's sides touch them first, on both sides of the midrib
    plant = _plant({"z": 0.20, "width": 0.062, "curl": 0.006})
    mech = LeafMechanics(plant)
    _lift(mech, 0.05, 0.02)
    assert not [e for e in mech.events if e.kind == "slip"]
    assert mech.deflection(10) > math.radians(10)
    # held by one margin only (ring shifted sideways), the leaf slides off that edge
    one = LeafMechanics(plant)
    x, y = 0.05 + RC, 0.031 - RC
    _path(one, [x, y, 0.19], [x, y, 0.215])
    assert [(e.kind, e.reason) for e in one.events if e.kind == "slip"] == [("slip", "edge")]
