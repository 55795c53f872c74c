import numpy as np
import pytest

from plans.cartesian import cartesian_path
from plans.collision_world import CollisionWorld, box_obstacle
from plans.errors import (
    CartesianPathError,
    GoalInCollisionError,
    StartInCollisionError,
    UnreachableError,
)
from plans.motion_check import max_tool_spacing, motion_valid, path_collisions
from plans.planner import JointPlanner, PlannerSettings


def _blocked_detour(robot, site, home):
    """A goal whose straight joint motion sweeps the forearm through a box (sampling needed)."""
    q_goal = home.copy()
    q_goal[0] -= 0.8
    mid = robot.fk((home + q_goal) / 2)[:3, 3]
    world = CollisionWorld(robot, site.obstacles + [box_obstacle("block", mid, [0.06] * 3)],
                           clearance=0.01)
    return world, q_goal


def test_planner_goes_around_an_obstacle_on_the_straight_line(robot, site, home):
    world, q_goal = _blocked_detour(robot, site, home)
    assert world.is_valid(home) and world.is_valid(q_goal)
    assert not motion_valid(world, home, q_goal, 0.005)
    path = JointPlanner(world, PlannerSettings(time_limit=5.0)).plan(home, q_goal)
    assert path.planner == "RRTConnect" and len(path.waypoints) >= 3
    np.testing.assert_allclose(path.waypoints[0], home)
    np.testing.assert_allclose(path.waypoints[-1], q_goal)
    assert path_collisions(world, path.waypoints, 0.005) == []
    assert max_tool_spacing(robot, path.waypoints, 0.005) <= 0.005


def test_start_in_collision_is_refused(plant_world, robot, home, T_world_plant):
    # the plant moved onto the arm's parked pose
    T = T_world_plant.copy()
    T[:3, 3] = robot.fk(home)[:3, 3] - [0, 0, 0.05]
    plant_world.set_plant(plant_world.plant, T)
    with pytest.raises(StartInCollisionError, match="start configuration collides"):
        JointPlanner(plant_world).plan(home, home + 0.1)


def test_unreachable_target_is_refused(plant_world, ik, home):
    T = np.eye(4)
    T[:3, 3] = [1.0, 0.0, 0.3]  # a metre beyond the turntable, far out of reach
    with pytest.raises(UnreachableError):
        JointPlanner(plant_world).plan_to_pose(home, T, ik, goal_tries=4)


def test_a_goal_inside_the_plant_gets_no_path(plant_world, ik, home, T_world_plant):
    T = np.eye(4)
    T[:3, 3] = T_world_plant[:3, 3] + [0.07, 0.0, 0.25]  # the TCP on leaf 1's centre
    T[:3, :3] = np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    with pytest.raises(GoalInCollisionError, match="tool itself would touch .*leaf-1"):
        JointPlanner(plant_world).plan_to_pose(home, T, ik, goal_tries=8)


def test_straight_tool_line_is_followed_and_verified(world, ik, robot, work_q):
    q0 = work_q
    T1 = robot.fk(q0)
    T1[:3, 3] += [0.0, 0.0, -0.05]
    Q = cartesian_path(world, ik, q0, T1)
    X = robot.tcp_position_batch(Q)
    a, b = robot.fk(q0)[:3, 3], T1[:3, 3]
    off = np.linalg.norm(np.cross(X - a, b - a), axis=1) / np.linalg.norm(b - a)
    assert off.max() < 1e-4 and np.linalg.norm(X[-1] - b) < 1e-4
    np.testing.assert_allclose(robot.fk(Q[-1])[:3, :3], T1[:3, :3], atol=1e-4)


def test_straight_line_into_an_obstacle_is_a_typed_error(robot, site, ik, work_q):
    q0 = work_q
    T1 = robot.fk(q0)
    T1[:3, 3] += [0.0, 0.0, -0.08]
    wall = box_obstacle("wall", robot.fk(q0)[:3, 3] - [0, 0, 0.06], [0.1, 0.1, 0.01])
    world = CollisionWorld(robot, [wall], clearance=0.005)
    with pytest.raises(CartesianPathError, match="collision at .*wall"):
        cartesian_path(world, ik, q0, T1)


def test_other_planners_are_selectable_and_unknown_ones_refused(robot, site, home):
    from plans.errors import ModelError

    with pytest.raises(ModelError, match="unknown planner 'Dijkstra'"):
        PlannerSettings(planner="Dijkstra")
    world, q_goal = _blocked_detour(robot, site, home)
    path = JointPlanner(world, PlannerSettings(planner="BKPIECE1", time_limit=10.0)).plan(
        home, q_goal)
    assert path.planner == "BKPIECE1"
    assert path_collisions(world, path.waypoints, 0.005) == []


def test_a_solve_stops_at_its_iteration_budget_and_says_so(robot, site, home, monkeypatch):
    """No motion is valid (the checker says so), so only the budget can end the solve."""
    import plans.planner as planner_module
    from plans.errors import ModelError, NoPathError

    world, q_goal = _blocked_detour(robot, site, home)
    monkeypatch.setattr(planner_module, "motion_valid", lambda *a, **k: False)
    planner = JointPlanner(world, PlannerSettings(time_limit=30.0, max_iterations=25))
    with pytest.raises(NoPathError, match="within 25 iterations"):
        planner.plan(home, q_goal)
    assert planner.last_iterations == 26  # OMPL asked once more and was told to stop
    assert planner.last_solve_s < 30.0
    for bad in (0, -3, 2.5):
        with pytest.raises(ModelError, match="max_iterations must be a positive integer"):
            PlannerSettings(max_iterations=bad)


def test_counted_shortcuts_do_not_depend_on_the_clock(robot, site, home, monkeypatch):
    """A loaded machine is a slow clock: 50 ms pass between two looks at it.  Timed, the
    shortcut pass then tries nothing; counted, it tries the same number as on an idle one."""
    import plans.planner as planner_module

    world, q_goal = _blocked_detour(robot, site, home)
    path = JointPlanner(world, PlannerSettings(time_limit=10.0)).plan(home, q_goal)
    detour = path.waypoints  # ≥ 3 waypoints whatever the shortcuts do: the line is blocked
    clock = iter(np.arange(0.0, 1e6, 0.05))
    monkeypatch.setattr(planner_module.time, "perf_counter", lambda: float(next(clock)))
    timed = JointPlanner(world, PlannerSettings(simplify_time=0.05))
    timed.shortcut(detour, frozenset())
    counted = JointPlanner(world, PlannerSettings(simplify_time=0.05, shortcut_tries=7))
    counted.shortcut(detour, frozenset())
    assert timed.last_shortcut_tries <= 1 and counted.last_shortcut_tries == 7
