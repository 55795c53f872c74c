import numpy as np
import pytest
from test_inspection_fixtures import registration_at_site, tiny_twin

from plans import primitives as P
from plans.errors import GoalInCollisionError
from plans.kinematics import IKSolver
from plans.planner import JointPlanner, PlannerSettings
from plans.plant_obstacles import LeafSurface, PlantObstacles, PotCylinder, StemTube


def test_leaf_model_takes_the_petiole_start_as_hinge_and_q_in_the_blade():
    lf = P.leaf_model(tiny_twin(), 4)
    np.testing.assert_allclose(lf.hinge, [0, 0, 0.15])
    np.testing.assert_allclose(lf.axis, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(lf.hinge_axis, [0, -1, 0], atol=1e-12)  # + lifts the tip
    assert lf.length == pytest.approx(0.06)
    assert lf.lever(0.0) == pytest.approx(0.07)
    with pytest.raises(Exception, match="not a leaf"):
        P.leaf_model(tiny_twin(), 2)


def test_alignment_turns_q_onto_the_camera_axis(station_cfg, site):
    reg, _ = registration_at_site(station_cfg, site, yaw=0.4)
    lf = P.leaf_model(tiny_twin(), 4)
    th = P.alignment_angle(reg, lf)
    q_cam = reg.T_cam_plant(th)[:3, :3] @ lf.axis
    # the paper's: along the camera z (tip away from the lens), nothing sideways in the image
    assert q_cam[2] > 0.9 and abs(q_cam[0]) < 1e-9
    th_t = P.alignment_angle(reg, lf, toward=True)
    q_t = reg.T_cam_plant(th_t)[:3, :3] @ lf.axis
    assert q_t[2] < -0.9 and abs(q_t[0]) < 1e-9
    assert P.alignment_error(reg, lf, th_t) == pytest.approx(np.pi)
    assert P.alignment_error(reg, lf, th) == pytest.approx(0.0, abs=1e-9)
    assert P.alignment_error(reg, lf, th + 0.2) == pytest.approx(0.2, abs=1e-9)
    angs = P.alignment_angles(reg, lf, np.radians(10), 5)
    assert angs[0] == pytest.approx(th) and len(angs) == 5
    assert max(P.alignment_error(reg, lf, a) for a in angs) == pytest.approx(np.radians(10))
    # low leaf, camera above it: its underside is hidden; raise the leaf above the camera and
    # it is the top
    assert P.hidden_side(lf, reg.T_cam_plant(th_t)) == "underside"
    high = P.leaf_model(tiny_twin(leaf_height=0.30), 4)
    assert P.hidden_side(high, reg.T_cam_plant(th_t)) == "top"


def test_arc_keeps_the_ring_on_the_same_blade_point_and_turns_it_by_phi():
    lf = P.leaf_model(tiny_twin(), 4)
    T_c = P.contact_pose(lf, P.ToolPlacement("below", offset=0.01), np.array([1.0, 0, 0]))
    m = P.Manipulation("lift", d=0.04, phi=np.radians(20), path="arc")
    poses = m.poses(lf, T_c, 0.01, n=5)
    r0 = np.linalg.norm(T_c[:3, 3] - lf.hinge)
    for T in poses:
        assert np.linalg.norm(T[:3, 3] - lf.hinge) == pytest.approx(r0)
    assert np.linalg.norm(poses[-1][:3, 3] - T_c[:3, 3]) == pytest.approx(0.04)
    assert poses[-1][2, 3] > T_c[2, 3]  # a lift goes up
    turn = np.degrees(np.arccos(np.clip(poses[-1][:3, 2] @ T_c[:3, 2], -1, 1)))
    assert turn == pytest.approx(20.0)
    beta = m.leaf_angle(lf, 0.01)
    assert beta == pytest.approx(2 * np.arcsin(0.04 / (2 * 0.08)))


def test_line_goes_straight_and_its_leaf_angle_is_the_hinge_angle():
    lf = P.leaf_model(tiny_twin(), 4)
    T_c = P.contact_pose(lf, P.ToolPlacement("above"), np.array([1.0, 0, 0]))
    m = P.Manipulation("push", d=0.03, phi=0.3, path="line")
    end = m.poses(lf, T_c, 0.0, n=3)[-1]
    np.testing.assert_allclose(end[:3, 3] - T_c[:3, 3], [0, 0, -0.03], atol=1e-12)
    assert m.leaf_angle(lf, 0.0) == pytest.approx(-np.arctan2(0.03, 0.07))
    assert P.paper_distance(0.05) == pytest.approx(0.65 * 0.05)
    assert P.paper_distance(0.2) == pytest.approx(0.9 * 0.2)
    with pytest.raises(ValueError):
        P.Manipulation("lift", d=0.0, phi=0.0)


def test_contact_pose_is_parallel_to_the_leaf_and_tilt_turns_about_q():
    lf = P.leaf_model(tiny_twin(), 4)
    T = P.contact_pose(lf, P.ToolPlacement("below", offset=0.02, tilt=np.radians(10)),
                       np.array([1.0, 0.2, 0]))
    np.testing.assert_allclose(T[:3, 3], lf.centre + 0.02 * lf.axis)
    assert np.degrees(np.arccos(T[:3, 2] @ lf.normal)) == pytest.approx(10.0)
    assert abs(T[:3, 2] @ lf.axis) < 1e-12  # tilted about q_i, not along it
    grid = P.placement_grid(lf, "below")
    assert grid[0] == P.ToolPlacement("below", 0.0, 0.0, 0.0, 0.05)  # the paper's pose first
    assert len({(g.offset, g.yaw, g.tilt, g.standoff) for g in grid}) == len(grid)


def _ctx(robot, site, limits, world):
    return P.PlanningContext(world, JointPlanner(world, PlannerSettings(time_limit=3.0)),
                             IKSolver(robot, seed=0), limits, site.T_world_base)


def _plant(leaf_pts, extra=()):
    return PlantObstacles(leaves=[LeafSurface(1, points=leaf_pts), *extra],
                          stems=[StemTube("stem", np.array([[0, 0, 0.1], [0, 0, 0.33]]), 0.005)],
                          pot=PotCylinder(0.06, 0.10))


def test_planned_lift_touches_only_the_target_and_returns_to_park(robot, site, limits, home,
                                                                  world, make_leaf):
    T_wp = site.T_world_turntable(0.0)
    world.set_plant(_plant(make_leaf([0.07, 0.0, 0.25])), T_wp)
    ctx = _ctx(robot, site, limits, world)
    c = np.array([0.07, 0, 0.25])
    lf = P.LeafModel(1, c, np.array([0, 0, 1.0]), np.array([1.0, 0, 0]),
                     np.array([0.0, 0, 0.25]), 0.06, make_leaf(c)).transformed(T_wp)
    m = P.Manipulation("lift", 0.03, np.radians(20))
    plan, pl = P.plan_primitives(ctx, lf, P.placement_grid(lf, "below"), m, home, home,
                                 max_placements=6)
    names = [s.name for s in plan.segments]
    assert names[0] == "transit" and names[-1] == "park" and "lift" in names
    assert names.index("lift") + 1 == names.index("lower")
    touch = frozenset({("ring_tool", "leaf-1")})
    for s in plan.segments:
        assert s.allowed_contacts in (frozenset(), touch)
        assert s.allowed_contacts == frozenset() if s.kind == "joint" else True
    np.testing.assert_allclose(plan.segments[-1].trajectory.positions[-1], home, atol=1e-9)
    for a, b in zip(plan.segments, plan.segments[1:], strict=False):
        np.testing.assert_allclose(a.trajectory.positions[-1], b.trajectory.positions[0],
                                   atol=1e-6)
    lift = next(s for s in plan.segments if s.name == "lift")
    T_end = robot.fk(lift.trajectory.positions[-1])
    T_c = P.contact_pose(lf, pl, lf.centre - ctx.shoulder() * [1, 1, 0])
    want = m.poses(lf, T_c, pl.offset)[-1]
    assert np.linalg.norm(T_end[:3, 3] - want[:3, 3]) < 2e-3
    assert plan.meta["manipulation"]["d_m"] == pytest.approx(0.03)


def test_a_leaf_boxed_in_by_neighbours_has_no_plan(robot, site, limits, home, world, make_leaf):
    T_wp = site.T_world_turntable(0.0)
    c = np.array([0.07, 0.0, 0.25])
    others = [LeafSurface(2, points=make_leaf(c + [0, 0, 0.012], size=0.14)),
              LeafSurface(3, points=make_leaf(c - [0, 0, 0.012], size=0.14))]
    world.set_plant(_plant(make_leaf(c), others), T_wp)
    ctx = _ctx(robot, site, limits, world)
    lf = P.LeafModel(1, c, np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), np.zeros(3), 0.06,
                     make_leaf(c)).transformed(T_wp)
    with pytest.raises(GoalInCollisionError, match="placement"):
        P.plan_primitives(ctx, lf, P.placement_grid(lf, "below"),
                          P.Manipulation("lift", 0.03, 0.2), home, home)


def test_hinge_hypotheses_follow_the_petiole_chain_to_the_stem():
    from dataclasses import replace

    from reconstruction.twin.model import Component, Polyline

    tw = tiny_twin()
    pet = tw.component(3)
    lower = np.array([[0, 0, 0.12], pet.polyline.points[0]])
    low = Component(5, "side_stem", lower.mean(0), np.array([0, 0, 1.0]), lower, 2,
                    base=lower[0], polyline=Polyline(lower, np.array([0.002, 0.002])), parent=2)
    comps = [replace(c, parent=5) if c.id == 3 else c for c in tw.components] + [low]
    lf = P.leaf_model(replace(tw, components=comps), 4)
    # where the petiole starts (on its branch) first, then the branch's start on the stem,
    # then the blade base
    np.testing.assert_allclose(lf.hinges[0], [0, 0, 0.15])
    np.testing.assert_allclose(lf.hinges[1], [0, 0, 0.12])
    np.testing.assert_allclose(lf.hinges[2], lf.centre - [0.03, 0, 0])
    assert lf.petiole == 3
    np.testing.assert_allclose(lf.hinge, [0, 0, 0.15])
    np.testing.assert_allclose(lf.with_hinge(1).hinge, [0, 0, 0.12])
    np.testing.assert_allclose(lf.with_hinge(1).transformed(np.eye(4)).hinges[1], [0, 0, 0.12])


def _flat_leaf(length=0.065, width=0.04, n=60):
    """A flat elliptic blade in the xy plane, base at x = -length/2, q along +x."""
    g = np.linspace(-1, 1, n)
    X, Y = np.meshgrid(g * length / 2, g * width / 2)
    keep = (X / (length / 2)) ** 2 + (Y / (width / 2)) ** 2 <= 1
    pts = np.c_[X[keep], Y[keep], np.zeros(keep.sum())]
    return P.LeafModel(1, np.zeros(3), np.array([0, 0, 1.0]), np.array([1.0, 0, 0]),
                       np.array([-0.08, 0, 0]), length, pts)


def test_ring_support_refuses_a_ring_crossing_the_tip_and_holds_one_toward_the_base():
    from dataclasses import replace

    lf = _flat_leaf()  # 6.5 cm: centred, the 58 mm ring crosses the blade at its tip and base
    assert P.ring_support(lf, 0.0) == 0.0
    assert P.ring_support(lf, -0.02) > 0.5  # one tube arc across the blade's middle
    # the handle run under the blade from beyond the tip meets it there first
    assert P.ring_support(lf, -0.015, heading=np.pi) < P.ring_support(lf, -0.015,
                                                                       heading=np.pi / 2)
    droop = lf.points.copy()  # the tip 10 mm down: the tube near it meets the tip first
    droop[:, 2] -= 0.010 * np.clip(droop[:, 0] / 0.0325, 0, 1) ** 2
    assert P.ring_support(replace(lf, points=droop), 0.005) == 0.0
    assert P.ring_support(_flat_leaf(0.14, 0.09), 0.0) > 0.9  # the ring inside a large blade


def test_a_ring_borne_by_both_side_edges_of_a_cupped_blade_is_not_held():
    from dataclasses import replace

    lf = _flat_leaf(0.14, 0.044)  # narrower than the 58 mm ring, the edges 5 mm up
    cup = lf.points.copy()
    cup[:, 2] += 0.005 * (cup[:, 1] / 0.022) ** 2
    cupped = replace(lf, points=cup)
    # pushed from above, the tube meets the two raised edges first and nothing inside
    assert P.ring_support(cupped, 0.0, side="above") == 0.0
    # lifted from below, the tube's arcs meet the blade along its midline
    assert P.ring_support(cupped, 0.0, side="below") > 0.5


def test_ring_support_tolerance_follows_the_twins_height_noise():
    from dataclasses import replace

    lf = _flat_leaf(0.10, 0.07, n=80)
    droop = lf.points.copy()  # the tip 2.5 mm down: a ring at +2 cm meets the tip zone first
    droop[:, 2] -= 0.0025 * np.clip(droop[:, 0] / 0.05, 0, 1) ** 2
    sharp = replace(lf, points=droop)
    assert P.ring_support(sharp, 0.02) == 0.0  # a clean twin tells the tip touches first
    assert P.ring_support(sharp, 0.02, tol=0.003) > 0.0  # what the old fixed 3 mm said
    assert P.ring_support(sharp, -0.01) > 0.5
    noisy = droop.copy()  # a twin 1.5 mm noisy cannot tell: the tolerance widens with it
    noisy[:, 2] += np.random.default_rng(0).normal(0, 0.0015, len(noisy))
    assert P.ring_support(replace(lf, points=noisy), 0.02) > 0.0


def test_placement_set_comes_in_from_every_side_and_heading_sets_the_handle():
    lf = _flat_leaf()
    pls = P.placement_set(lf, "below")
    heads = {round(np.degrees(p.heading)) for p in pls}
    assert {0, 90, 180, 270} <= heads and {p.across for p in pls} > {0.0}
    pl = P.ToolPlacement("below", -0.01, heading=np.pi, across=0.005)
    T = P.contact_pose(lf, pl, np.array([0.0, 1.0, 0]))  # toward is ignored with a heading
    np.testing.assert_allclose(T[:3, 0], [-1, 0, 0], atol=1e-12)  # handle from beyond the tip
    np.testing.assert_allclose(T[:3, 3], [-0.01, 0.005, 0], atol=1e-12)
    assert P.ToolPlacement.from_json(pl.to_json()) == pl
    old = {"side": "above", "offset_m": 0.0, "yaw_rad": 0.1, "tilt_rad": 0.0, "standoff_m": 0.05}
    assert P.ToolPlacement.from_json(old) == P.ToolPlacement("above", 0.0, 0.1, 0.0, 0.05)


def test_ring_side_is_the_side_the_blade_point_moves_away_from():
    from dataclasses import replace

    # hinge behind the blade, in its plane: +β moves every blade point up — the paper's rule
    lf = _flat_leaf()
    assert lf.normal_rate(0.0) > 0
    assert P.ring_side(lf, "lift", 0.0) == "below" and P.ring_side(lf, "push", 0.0) == "above"
    # a blade hanging from a long petiole: hinge 12 cm below it and projecting 2 cm tipward of
    # the centre — +β (tip toward +normal) moves the centre DOWN, so a lift at the centre must
    # come from above; 3 cm tipward (beyond the hinge's foot) from below again
    hang = replace(lf, hinge=np.array([0.02, 0.0, -0.12]))
    assert P.ring_side(hang, "lift", 0.0) == "above"
    assert P.ring_side(hang, "lift", 0.03) == "below"
    assert P.ring_side(hang, "push", 0.0) == "below"
    # what the arc does agrees: the ring centre's motion along the normal has the sign that
    # keeps the ring on the side it came from pressing into the blade
    for leaf, off in ((lf, 0.0), (hang, 0.0), (hang, 0.03)):
        for kind in ("lift", "push"):
            side = P.ring_side(leaf, kind, off)
            T_c = P.contact_pose(leaf, P.ToolPlacement(side, offset=off), np.array([1.0, 0, 0]))
            m = P.Manipulation(kind, d=0.01, phi=0.0)
            dn = (m.poses(leaf, T_c, off, n=2)[0][:3, 3] - T_c[:3, 3]) @ leaf.normal
            assert dn > 0 if side == "below" else dn < 0
    # |rate| / lever: the hanging blade's centre moves mostly along the blade
    assert P.push_ratio(hang, 0.0) == pytest.approx(0.02 / np.hypot(0.02, 0.12))
    assert P.push_ratio(lf, 0.0) == pytest.approx(1.0)


def test_ring_support_counts_a_handle_crossing_a_side_margin():
    # the handle's axis starts 31 mm from the ring centre: from the side of a 66 mm blade it
    # runs out right under the margin (the thicker rod meets a drooping margin first)
    wide, narrow = _flat_leaf(0.14, 0.066), _flat_leaf(0.14, 0.034)
    side = np.pi / 2
    assert P.ring_support(wide, 0.0, heading=side) < P.ring_support(wide, 0.0) - 0.3
    assert P.ring_support(narrow, 0.0, heading=side) == pytest.approx(
        P.ring_support(narrow, 0.0))  # 14 mm clear of that margin: no matter


def test_a_rosettes_leaves_may_turn_at_the_crown_before_the_blade_base():
    from dataclasses import replace

    from reconstruction.twin.model import Component, Polyline

    tw = tiny_twin()  # a 3.5 cm petiole 5 cm up the stem: a stemmed plant, no crown
    assert P.rosette_crown(tw) is None
    assert len(P.leaf_model(tw, 4).hinges) == 2
    # a second long petiole leaving the main stem 1 cm up it, and the first one made long
    # (8 cm) from 2 cm up: most side stems on the main stem are a rosette's petioles
    pet = np.array([[0, 0, 0.12], [0.0, 0, 0.15], [0.035, 0, 0.15]])
    other = np.array([[0, 0, 0.11], [-0.02, 0, 0.16], [-0.06, 0, 0.18]])
    comps = [replace(c, polyline=Polyline(pet, np.full(3, 0.002)), points=pet)
             if c.id == 3 else c for c in tw.components]
    comps.append(Component(5, "side_stem", other.mean(0), np.array([-1.0, 0, 0]), other, 3,
                           base=other[0], polyline=Polyline(other, np.full(3, 0.002)),
                           parent=2))
    ros = replace(tw, components=comps)
    np.testing.assert_allclose(P.rosette_crown(ros), [0, 0, 0.10])
    lf = P.leaf_model(ros, 4)
    # the petiole's start first, then the crown, then the blade base
    np.testing.assert_allclose(lf.hinges[0], [0, 0, 0.12])
    np.testing.assert_allclose(lf.hinges[1], [0, 0, 0.10])
    np.testing.assert_allclose(lf.hinges[2], lf.centre - [0.03, 0, 0])
    # one short petiole high on the stem beside one long low one: no majority, no crown
    short = np.array([[0, 0, 0.25], [0.02, 0, 0.25]])
    comps[-1] = replace(comps[-1], polyline=Polyline(short, np.full(2, 0.002)), points=short)
    assert P.rosette_crown(replace(tw, components=comps)) is None


def test_a_rolled_blade_turns_about_a_level_axis_across_its_heading():
    """A petiole bends in the upright plane through the leaf's heading: a blade rolled 30°
    about its midrib (and pitched 20° up) still turns about the level axis across it, not
    about the tilted one in its own plane."""
    lf = _flat_leaf()
    R = P.rotation(np.array([0.0, -1.0, 0.0]), np.radians(20)) @ P.rotation(
        np.array([1.0, 0, 0]), np.radians(30))
    rolled = P.LeafModel(1, np.zeros(3), R @ lf.normal, R @ lf.axis, lf.hinge, lf.length,
                         lf.points @ R.T)
    np.testing.assert_allclose(rolled.hinge_axis, [0, -1, 0], atol=1e-12)
    upright = P.LeafModel(1, np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                          lf.hinge, lf.length, lf.points)  # no heading: across it, in its plane
    np.testing.assert_allclose(upright.hinge_axis, [0, 1, 0], atol=1e-12)
