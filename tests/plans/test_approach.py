import numpy as np
import pytest

from plans.approach import leaf_frame, plan_leaf_inspection
from plans.kinematics import IKSolver
from plans.plan_file import read_plan, verify_plan, write_plan
from plans.planner import JointPlanner


def test_leaf_frame_from_points(make_leaf):
    c, n = leaf_frame(make_leaf([0.1, 0.2, 0.3], tilt=0.4))
    np.testing.assert_allclose(c, [0.1, 0.2, 0.3], atol=1e-12)
    np.testing.assert_allclose(n, [0, -np.sin(0.4), np.cos(0.4)], atol=1e-9)


def test_inspection_plan_from_above_touches_only_the_target_leaf(robot, site, limits, home,
                                                                 tmp_path, make_leaf):
    from plans.collision_world import CollisionWorld
    from plans.plant_obstacles import LeafSurface, PlantObstacles, PotCylinder, StemTube

    plant = PlantObstacles(
        leaves=[LeafSurface(1, points=make_leaf([0.07, 0.0, 0.25])),
                LeafSurface(2, points=make_leaf([0.0, 0.07, 0.30])),
                LeafSurface(3, points=make_leaf([-0.07, 0.0, 0.20]))],
        stems=[StemTube("stem", np.array([[0, 0, 0.1], [0, 0, 0.33]]), 0.005)],
        pot=PotCylinder(0.06, 0.10))
    world = CollisionWorld(robot, site.obstacles, clearance=site.clearance,
                           workspace=site.workspace)
    world.set_plant(plant, site.T_world_turntable(0.0))
    plan = plan_leaf_inspection(world, JointPlanner(world), IKSolver(robot, seed=0), home, 1,
                                "above", limits)
    names = [s.name for s in plan.segments]
    assert names == ["transit", "approach", "push", "release", "retreat"]
    touch = {s.name: s.allowed_contacts for s in plan.segments}
    assert touch["push"] == touch["release"] == frozenset({("ring_tool", "leaf-1")})
    assert touch["transit"] == touch["approach"] == touch["retreat"] == frozenset()
    # the push really goes through the (rest-pose) leaf: without its rule it would collide
    hits = {h for q in plan.segments[2].trajectory.positions[::5] for h in world.collisions(q)}
    assert {h.obstacle for h in hits} == {"leaf-1"}
    assert verify_plan(plan, world, q_start=home)["world_digest_matches"]
    back = read_plan(write_plan(plan, tmp_path / "plan.json"))
    verify_plan(back, world, limits, q_start=home)


def test_a_transit_whose_timed_spline_strays_is_planned_again(robot, site, limits, home,
                                                              make_leaf, monkeypatch):
    """The planner is randomised and time-limited: the transit it returns can be one whose timed
    spline grazes the plant between the path's checked points (seen on a loaded CI machine).
    Then another transit is planned instead of failing the leaf."""
    import plans.approach as approach
    from plans.collision_world import CollisionWorld
    from plans.errors import TimingError
    from plans.plant_obstacles import LeafSurface, PlantObstacles, PotCylinder, StemTube

    plant = PlantObstacles(leaves=[LeafSurface(1, points=make_leaf([0.07, 0.0, 0.25]))],
                           stems=[StemTube("stem", np.array([[0, 0, 0.1], [0, 0, 0.33]]), 0.005)],
                           pot=PotCylinder(0.06, 0.10))
    world = CollisionWorld(robot, site.obstacles, clearance=site.clearance,
                           workspace=site.workspace)
    world.set_plant(plant, site.T_world_turntable(0.0))
    real, transits = approach.timed_and_checked, []

    def first_transit_strays(world_, path, limits_, allowed, *a, **kw):
        if np.allclose(path[0], home) and not allowed:
            transits.append(path)
            if len(transits) == 1:
                raise TimingError("the timed trajectory leaves the checked path (test)")
        return real(world_, path, limits_, allowed, *a, **kw)

    monkeypatch.setattr(approach, "timed_and_checked", first_transit_strays)
    plan = approach.plan_leaf_inspection(world, JointPlanner(world), IKSolver(robot, seed=0),
                                         home, 1, "above", limits)
    assert len(transits) == 2  # planned again once
    assert np.allclose(plan.segments[0].waypoints[0], home)
    assert verify_plan(plan, world, q_start=home)["world_digest_matches"]

    def always_strays(*a, **kw):
        raise TimingError("the timed trajectory leaves the checked path (test)")

    monkeypatch.setattr(approach, "timed_and_checked", always_strays)
    with pytest.raises(TimingError):  # every try strays: the error, not a plan
        approach.plan_leaf_inspection(world, JointPlanner(world), IKSolver(robot, seed=0),
                                      home, 1, "above", limits,
                                      approach.ApproachSettings(transit_tries=2))
