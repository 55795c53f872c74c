import numpy as np
import pytest

from plans.collision_world import CollisionWorld, Hit
from plans.errors import PlantModelError
from plans.plant_obstacles import (
    LeafSurface,
    PlantObstacles,
    PotCylinder,
    StemTube,
    leaf_surface_mesh,
)


def test_parked_pose_is_free_and_the_torso_is_an_obstacle(world, home):
    assert world.collisions(home) == []
    names = {o.name for o in world.obstacles}
    assert {"yumi_body", "turntable", "bench", "brio-camera", "brio-stand", "lightbox"} <= names


def _world_with_tool_inside(robot, site, q, solid: str):
    """A plant placed so the ring tool sits deep inside its pot (or stem): a solid, not a skin."""
    T_tcp = robot.fk(q)
    T = np.eye(4)
    T[:3, 3] = T_tcp[:3, 3] - [0, 0, 0.2]
    if solid == "pot":
        plant = PlantObstacles([], [], PotCylinder(0.09, 0.4))
    else:
        plant = PlantObstacles([], [StemTube("stem", np.array([[0, 0, 0.0], [0, 0, 0.4]]), 0.09)],
                               PotCylinder(0.01, 0.01))
    w = CollisionWorld(robot, [], clearance=0.0)
    w.set_plant(plant, T)
    return w


@pytest.mark.parametrize("solid", ["pot", "stem"])
def test_a_link_inside_a_solid_still_collides(robot, site, solid):
    q = np.array([0.0, -1.0, 0.0, -0.8, 0.0, 0.6, 0.0])
    w = _world_with_tool_inside(robot, site, q, solid)
    hits = w.collisions(q)
    assert Hit("ring_tool", solid) in hits or any(h.obstacle.startswith(solid) for h in hits
                                                  if h.link == "ring_tool")


def test_leaf_mesh_from_points_follows_the_surface(make_leaf):
    P = make_leaf([0, 0, 0], size=0.06, tilt=0.3, n=10)
    V, F = leaf_surface_mesh(P)
    assert len(F) >= 2 * 9 * 9 * 0.9  # nearly the full grid of triangles
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.all(np.abs(n @ [0, -np.sin(0.3), np.cos(0.3)]) > 0.999)  # in the leaf's plane


def test_ring_through_a_leaf_collides_unless_that_contact_is_allowed(robot, make_leaf):
    q = np.array([0.0, -1.0, 0.0, -0.8, 0.0, 0.6, 0.0])
    T_tcp = robot.fk(q)
    # a leaf right across the ring's centre, the plant frame placed so
    T = np.eye(4)
    T[:3, 3] = T_tcp[:3, 3] - [0, 0, 0.3]
    leaf = LeafSurface(7, points=make_leaf([0, 0, 0.3], size=0.08))
    plant = PlantObstacles([leaf], [], PotCylinder(0.01, 0.01))
    w = CollisionWorld(robot, [], clearance=0.005)
    w.set_plant(plant, T)
    assert Hit("ring_tool", "leaf-7") in w.collisions(q)
    allowed = frozenset({("ring_tool", "leaf-7")})
    assert all(h.link != "ring_tool" or h.obstacle != "leaf-7" for h in w.collisions(q, allowed))
    # the allowance is for the tool only: another link touching the leaf is still a collision
    far = w.collisions(q, frozenset({("link_7_r", "leaf-7")}))
    assert Hit("ring_tool", "leaf-7") in far


def test_clearance_inflates_the_robot(robot, make_leaf):
    q = np.array([0.0, -1.0, 0.0, -0.8, 0.0, 0.6, 0.0])
    p = robot.fk(q)[:3, 3]
    # a plate 20 mm below the TCP: the ring's tube (outer radius 33 mm in its plane) is clear of
    # it at zero clearance only if the ring plane is parallel; place it 50 mm below instead
    plate = LeafSurface(1, points=make_leaf([0, 0, 0], size=0.2))
    for clearance, expect in ((0.0, False), (0.06, True)):
        w = CollisionWorld(robot, [], clearance=clearance)
        T = np.eye(4)
        T[:3, 3] = p - [0, 0, 0.09]
        w.set_plant(PlantObstacles([plate], [], PotCylinder(0.001, 0.001)), T)
        assert (Hit("ring_tool", "leaf-1") in w.collisions(q)) == expect, clearance


def test_a_twin_without_mesh_is_refused_with_a_clear_error(world, T_world_plant):
    bad = PlantObstacles([LeafSurface(4, points=np.zeros((3, 3)))], [], PotCylinder(0.06, 0.1))
    with pytest.raises(PlantModelError, match="leaf-4: no surface mesh and 3 surface points"):
        world.set_plant(bad, T_world_plant)
    empty = PlantObstacles([LeafSurface(5)], [], PotCylinder(0.06, 0.1))
    with pytest.raises(PlantModelError, match="leaf-5"):
        world.set_plant(empty, T_world_plant)


def test_self_collision_is_seen_and_the_built_pose_is_free(world):
    assert not [h for h in world.collisions(np.zeros(7)) if h.obstacle.startswith("link")]
    rng = np.random.default_rng(0)
    found = 0
    for q in rng.uniform(world.robot.lower, world.robot.upper, (300, 7)):
        found += any(h.obstacle.startswith("link_") for h in world.collisions(q))
    assert found > 0


def test_set_plant_replaces_the_previous_plant(plant_world, plant, site):
    n = len(plant_world.obstacles)
    plant_world.set_plant(plant, site.T_world_turntable(1.0))
    assert len(plant_world.obstacles) == n
    assert {"pot", "stem", "leaf-1", "leaf-2", "leaf-3"} <= {o.name for o in plant_world.obstacles}


def test_tool_check_from_the_tcp_pose_alone_agrees_with_the_full_check(plant_world):
    robot = plant_world.robot
    rng = np.random.default_rng(2)
    for q in rng.uniform(robot.lower, robot.upper, (100, 7)):
        full = {h for h in plant_world.collisions(q) if h.link in robot.tool_links}
        assert set(plant_world.tool_collisions(robot.fk(q))) == full


def test_states_beyond_the_joint_limits_are_invalid(world, home):
    q = home.copy()
    q[3] = world.robot.upper[3] + 0.01
    assert not world.is_valid(q)
    assert world.check_state(q) == (False, None)


def test_moving_a_cached_plant_answers_as_a_fresh_world(plant_world, plant, site, robot):
    """The plant's geometry is built once and re-placed per plate angle: the hits must be
    those of a world that built it at that angle from scratch."""
    T = site.T_world_turntable(0.7)
    plant_world.set_plant(plant, site.T_world_turntable(0.0))
    plant_world.set_plant(plant, T)
    fresh = CollisionWorld(robot, [], clearance=plant_world.clearance)
    fresh.set_plant(plant, T)
    rng = np.random.default_rng(4)
    seen = 0
    for q in rng.uniform(robot.lower, robot.upper, (150, 7)):
        a = {h for h in plant_world.collisions(q) if h.obstacle in {o.name for o in fresh.obstacles
                                                                   if o.plant}}
        b = {h for h in fresh.collisions(q) if h.obstacle in {o.name for o in fresh.obstacles
                                                              if o.plant}}
        assert a == b
        seen += bool(b)
    assert seen > 0


def test_with_clearance_shares_the_obstacles_with_another_margin(robot, make_leaf):
    q = np.array([0.0, -1.0, 0.0, -0.8, 0.0, 0.6, 0.0])
    p = robot.fk(q)[:3, 3]
    plate = LeafSurface(1, points=make_leaf([0, 0, 0], size=0.2))
    T = np.eye(4)
    T[:3, 3] = p - [0, 0, 0.09]  # touched at 60 mm clearance, clear at 0 (the test above)
    wide = CollisionWorld(robot, [], clearance=0.06)
    tight = wide.with_clearance(0.0)
    for w in (wide, tight):
        w.set_plant(PlantObstacles([plate], [], PotCylinder(0.001, 0.001)), T)
    assert tight.clearance == 0.0 and wide.clearance == 0.06
    assert [o.name for o in tight.obstacles] == [o.name for o in wide.obstacles]
    assert Hit("ring_tool", "leaf-1") in wide.collisions(q)
    assert Hit("ring_tool", "leaf-1") not in tight.collisions(q)
    assert len(wide.tool_collisions(robot.fk(q), first=True)) == 1
    with pytest.raises(ValueError):
        wide.with_clearance(-0.001)
