import json

import numpy as np
import pytest

from plans.errors import PlanVerificationError
from plans.plan_file import (
    Plan,
    PlanSegment,
    read_plan,
    verify_plan,
    world_digest,
    write_plan,
)
from plans.planner import JointPlanner
from plans.timing import time_path


@pytest.fixture()
def plan(plant_world, robot, home, work_q, limits):
    path = JointPlanner(plant_world).plan(home, work_q)
    traj = time_path(robot, path.waypoints, limits, plant_points=plant_world.plant_points())
    back = time_path(robot, path.waypoints[::-1], limits)
    segs = [PlanSegment("transit", "joint", frozenset(), path.waypoints, traj, {"ok": True}),
            PlanSegment("retreat", "joint", frozenset({("ring_tool", "leaf-1")}),
                        path.waypoints[::-1], back)]
    return Plan(robot.joint_names, segs, limits, world_digest(plant_world),
                checks={"planner": path.planner}, meta={"leaf_id": 1})


def test_plan_json_round_trip_and_reverify(plan, plant_world, tmp_path, home):
    p = write_plan(plan, tmp_path / "inspection" / "1" / "plan.json")
    d = json.loads(p.read_text())
    assert d["format"] == "botany-bot/plan" and len(d["segments"]) == 2
    back = read_plan(p)
    assert back.joint_names == plan.joint_names
    assert back.segments[1].allowed_contacts == frozenset({("ring_tool", "leaf-1")})
    for a, b in zip(plan.segments, back.segments, strict=True):
        np.testing.assert_array_equal(a.trajectory.positions, b.trajectory.positions)
        np.testing.assert_array_equal(a.trajectory.times, b.trajectory.times)
        np.testing.assert_array_equal(a.waypoints, b.waypoints)
    report = verify_plan(back, plant_world, q_start=home)
    assert report["world_digest_matches"] and report["limits"]


def test_a_plan_is_never_overwritten(plan, tmp_path):
    p = write_plan(plan, tmp_path / "plan.json")
    with pytest.raises(FileExistsError):
        write_plan(plan, p)


def test_reverify_catches_a_moved_plant(plan, plant_world, robot, work_q):
    # the plant now stands where the tool ends up
    T = np.eye(4)
    T[:3, 3] = robot.fk(work_q)[:3, 3] - [0.0, 0.0, 0.15]
    plant_world.set_plant(plant_world.plant, T)
    with pytest.raises(PlanVerificationError, match="collides"):
        verify_plan(plan, plant_world)


def test_reverify_catches_a_tampered_speed(plan, plant_world, tmp_path):
    p = write_plan(plan, tmp_path / "plan.json")
    d = json.loads(p.read_text())
    seg = d["segments"][0]
    seg["times"] = (np.asarray(seg["times"]) * 0.5).tolist()  # twice as fast
    (tmp_path / "fast.json").write_text(json.dumps(d))
    with pytest.raises(PlanVerificationError, match="transit.*(velocity|acceleration)"):
        verify_plan(read_plan(tmp_path / "fast.json"), plant_world)


def test_malformed_plan_files_are_refused(tmp_path):
    (tmp_path / "a.json").write_text("{not json")
    with pytest.raises(PlanVerificationError, match="not valid JSON"):
        read_plan(tmp_path / "a.json")
    (tmp_path / "b.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(PlanVerificationError, match="not a Botany-Bot plan"):
        read_plan(tmp_path / "b.json")
