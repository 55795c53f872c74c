"""The YuMi right-arm twin: URDF facts, ring tool, safety checks before motion, contact stops,
and the contact geometry it relies on."""

import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from drivers.config_files import config_path
from drivers.interfaces import (
    Contact,
    ContactDetected,
    DeviceFault,
    DeviceState,
    DeviceTimeout,
    JointTrajectory,
    NotConnected,
    SafetyViolation,
)
from drivers.ring_tool import load_ring_tool_config
from sim.arm import ObstacleEnvironment, SimArm, SimRingTool
from sim.contacts import (
    BoxObstacle,
    CylinderObstacle,
    PointCloudObstacle,
    capsule_contacts,
    capsule_points_distance,
    capsule_solid_distance,
    segment_point_distances,
)

# The facts' limits in degrees (URDF kinematic order) and speeds in rad/s.
FACT_LIMITS_DEG = {
    "joint_1_r": (-168.5, 168.5, 3.1416),
    "joint_2_r": (-143.5, 43.5, 3.1416),
    "joint_7_r": (-168.5, 168.5, 3.1416),
    "joint_3_r": (-123.5, 80.0, 3.1416),
    "joint_4_r": (-290.0, 290.0, 6.9813),
    "joint_5_r": (-88.0, 138.0, 6.9813),
    "joint_6_r": (-229.0, 229.0, 6.9813),
}


@pytest.fixture(scope="module")
def arm0():
    """A model-only arm for kinematics (not connected)."""
    return SimArm()


class Recorder:
    """An ArmEnvironment that records calls and reports scripted contacts."""

    def __init__(self, contact_from_t=None, obj="leaf_3", link="ring_tool"):
        self.calls = []
        self.contact_from_t, self.obj, self.link = contact_from_t, obj, link

    def on_arm_motion(self, t, q, T_world_links, T_world_tcp):
        self.calls.append((t, q.copy()))
        assert T_world_tcp.shape == (4, 4) and "link_7_r" in T_world_links
        if self.contact_from_t is not None and t >= self.contact_from_t:
            return [Contact(self.link, self.obj, 0.002)]
        return []


def smooth(q0, q1, T, rate=50.0):
    """A rest-to-rest smoothstep trajectory from q0 to q1 over T seconds."""
    t = np.linspace(0.0, T, int(round(T * rate)) + 1)
    s = t / T
    s = 3 * s**2 - 2 * s**3
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    return JointTrajectory(t, q0 + s[:, None] * (q1 - q0))


def dq(j, v):
    out = np.zeros(7)
    out[j] = v
    return out


# ---- URDF facts ------------------------------------------------------------------------


def test_flange_at_zero_configuration(arm0):
    T = arm0.link_transforms(np.zeros(7))
    flange = T["gripper_r_base"][:3, 3]
    np.testing.assert_allclose(flange, [0.5685, 0.0059, 0.4146], atol=2e-3)
    np.testing.assert_allclose(T["yumi_body"], np.eye(4), atol=1e-12)
    assert np.linalg.norm(flange - T["link_2_r"][:3, 3]) == pytest.approx(0.474, abs=2e-3)


def test_joint2_to_flange_reach_over_limits(arm0):
    rng = np.random.default_rng(1)
    lim = arm0.limits
    d = [np.linalg.norm(arm0.frame_pose("gripper_r_base", q)[:3, 3]
                        - arm0.frame_pose("link_2_r", q)[:3, 3])
         for q in rng.uniform(lim.lower, lim.upper, size=(300, 7))]
    assert max(d) <= 0.59


def test_limits_from_urdf_match_facts(arm0):
    assert arm0.joint_names == tuple(FACT_LIMITS_DEG)
    lim = arm0.limits
    for j, (lo, hi, vmax) in enumerate(FACT_LIMITS_DEG.values()):
        assert lim.lower[j] == pytest.approx(np.radians(lo), abs=1e-4)
        assert lim.upper[j] == pytest.approx(np.radians(hi), abs=1e-4)
        assert arm0.urdf_velocity[j] == pytest.approx(vmax, abs=1e-4)
    np.testing.assert_allclose(lim.velocity, arm0.urdf_velocity)  # speed_scale 1
    assert np.all(lim.acceleration > 0)
    slow = SimArm(speed_scale=0.25)
    np.testing.assert_allclose(slow.limits.velocity, 0.25 * arm0.urdf_velocity)


def test_base_pose_moves_everything(arm0):
    T_wb = np.eye(4)
    T_wb[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T_wb[:3, 3] = [1.0, 2.0, 0.75]
    moved = SimArm(T_world_base=T_wb)
    q = np.full(7, 0.2)
    np.testing.assert_allclose(moved.tcp_pose(q), T_wb @ arm0.tcp_pose(q), atol=1e-12)
    c0, c1 = arm0.link_capsules(q), moved.link_capsules(q)
    np.testing.assert_allclose(c1[3][1], T_wb[:3, :3] @ c0[3][1] + T_wb[:3, 3], atol=1e-12)


# ---- ring tool -------------------------------------------------------------------------


def test_tcp_is_the_ring_centre_as_designed(arm0):
    cfg = load_ring_tool_config()
    q = np.array([0.3, -0.5, 0.2, 0.4, -0.3, 0.6, 0.1])
    T_flange_tcp = np.linalg.inv(arm0.frame_pose("gripper_r_base", q)) @ arm0.tcp_pose(q)
    np.testing.assert_allclose(T_flange_tcp, cfg["T_flange_tcp"], atol=1e-9)
    offset = cfg["handle"]["length"] + cfg["ring"]["inner_radius"] + 2 * cfg["ring"]["tube_radius"]
    assert offset == pytest.approx(0.12 + 0.025 + 0.008)
    assert cfg["tcp_offset"] == pytest.approx(offset)
    np.testing.assert_allclose(T_flange_tcp[:3, 3], [0, 0, offset], atol=1e-9)
    R = T_flange_tcp[:3, :3]
    np.testing.assert_allclose(R[:, 0], [0, 0, 1], atol=1e-9)  # x along the handle, outwards
    assert abs(R[2, 2]) < 1e-9  # ring normal ⟂ handle: the ring plane contains the handle axis
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_urdf_tool_geometry_agrees_with_yaml():
    cfg = load_ring_tool_config()
    root = ET.parse(config_path("robots", "yumi_right.urdf")).getroot()
    tool = next(link for link in root.iter("link") if link.get("name") == "ring_tool")
    cols = {c.get("name"): c for c in tool.iter("collision")}
    handle = cols.pop("handle").find("geometry/cylinder")
    assert float(handle.get("radius")) == pytest.approx(cfg["handle"]["radius"])
    assert float(handle.get("length")) == pytest.approx(cfg["handle"]["length"])
    assert len(cols) == cfg["ring"]["segments"]
    centre = cfg["T_flange_tcp"][:3, 3]
    r_mid = cfg["ring"]["inner_radius"] + cfg["ring"]["tube_radius"]
    arm = SimArm()
    for cap in [c for c in arm._capsules if c.link == "ring_tool" and c.name != "handle"]:
        assert cap.radius == pytest.approx(cfg["ring"]["tube_radius"])
        for p in (cap.a, cap.b):  # segment ends on the tube's centre-line circle
            assert np.linalg.norm(p - centre) == pytest.approx(r_mid, abs=1e-5)
            assert abs(p[1]) < 1e-9  # in the flange x-z plane
    tcp = next(j for j in root.iter("joint") if j.get("name") == "tcp_r_joint")
    xyz = [float(v) for v in tcp.find("origin").get("xyz").split()]
    np.testing.assert_allclose(xyz, cfg["T_flange_tcp"][:3, 3], atol=1e-9)
    tool_dev = SimRingTool()
    np.testing.assert_allclose(tool_dev.tcp(), cfg["T_flange_tcp"])


def test_ring_hole_is_free_and_the_ring_touches(arm0):
    T_tcp = arm0.tcp_pose(np.zeros(7))
    c = T_tcp[:3, 3]
    caps = arm0.link_capsules(np.zeros(7))
    stem = PointCloudObstacle("stem", c[None], radius=0.02)  # a 40 mm stem through the ring
    assert capsule_contacts(caps, [stem]) == []
    rim = c + 0.029 * T_tcp[:3, 1]  # on the tube's centre line
    hits = capsule_contacts(caps, [PointCloudObstacle("leaf", rim[None], radius=0.001)])
    assert [(h.link, h.obj) for h in hits] == [("ring_tool", "leaf")]


# ---- connection, e-stop ----------------------------------------------------------------


def test_not_connected():
    arm = SimArm()
    traj = smooth(np.zeros(7), dq(0, 0.1), 1.0)
    assert arm.state() == DeviceState.DISCONNECTED
    for call in (arm.joint_positions, arm.status, lambda: arm.execute(traj)):
        with pytest.raises(NotConnected):
            call()
    tool = SimRingTool(arm=arm)
    with pytest.raises(NotConnected):
        tool.contacts()
    arm.stop()  # the e-stop path never raises


def test_estop_refuses_motion_until_reset():
    env = Recorder()
    with SimArm(env=env) as arm:
        arm.stop()
        assert arm.state() == DeviceState.ESTOPPED
        with pytest.raises(SafetyViolation, match="e-stop"):
            arm.execute(smooth(np.zeros(7), dq(0, 0.2), 1.0))
        assert env.calls == []
        arm.reset_estop()
        st = arm.execute(smooth(np.zeros(7), dq(0, 0.2), 1.0))
        assert st.state == DeviceState.READY and not st.moving
        np.testing.assert_allclose(st.q, dq(0, 0.2))


def test_estop_during_motion_halts_there():
    class Stopper(Recorder):
        def on_arm_motion(self, t, q, T_world_links, T_world_tcp):
            if t >= 0.5:
                arm.stop()
            return super().on_arm_motion(t, q, T_world_links, T_world_tcp)

    with SimArm(env=Stopper()) as arm:
        with pytest.raises(DeviceFault, match="e-stopped"):
            arm.execute(smooth(np.zeros(7), dq(0, 0.4), 1.0))
        q = arm.joint_positions()
        assert 0 < q[0] < 0.4
        assert arm.state() == DeviceState.ESTOPPED


# ---- safety checks before motion -------------------------------------------------------


def _refused(arm, env, traj, match):
    q_before = arm.joint_positions()
    with pytest.raises(SafetyViolation, match=match) as err:
        arm.execute(traj)
    assert "nothing moved" in str(err.value)
    np.testing.assert_array_equal(arm.joint_positions(), q_before)
    assert env.calls == []
    return str(err.value)


def test_a_valid_trajectory_runs_at_250_hz():
    env = Recorder()
    with SimArm(env=env) as arm:
        target = np.array([0.3, -0.4, 0.2, 0.3, 0.2, 0.3, -0.2])
        st = arm.execute(smooth(np.zeros(7), target, 2.0))
        np.testing.assert_allclose(st.q, target)
        ts = np.array([c[0] for c in env.calls])
        assert len(ts) == 2 * 250 + 1
        np.testing.assert_allclose(np.diff(ts), 1 / 250)


def test_realtime_takes_wall_clock_time():
    with SimArm(realtime=True) as arm:
        t0 = time.monotonic()
        arm.execute(smooth(np.zeros(7), dq(0, 0.02), 0.2))
        assert time.monotonic() - t0 >= 0.19


def test_shared_clock_interlocks_and_faults():
    from sim.clock import SimClock
    from sim.faults import FaultPlan

    clock, faults, env = SimClock(start=10.0), FaultPlan(), Recorder()
    with SimArm(env=env, clock=clock, faults=faults) as arm:
        arm.execute(smooth(np.zeros(7), dq(0, 0.1), 1.5))
        assert clock.now() == pytest.approx(11.5)
        faults.inject(arm.name, "timeout", "execute")
        with pytest.raises(DeviceTimeout):
            arm.execute(smooth(dq(0, 0.1), np.zeros(7), 1.0))
        arm.add_interlock(lambda: "lightbox door open")
        n = len(env.calls)
        with pytest.raises(SafetyViolation, match="door open"):
            arm.execute(smooth(dq(0, 0.1), np.zeros(7), 1.0))
        assert len(env.calls) == n
        np.testing.assert_allclose(arm.joint_positions(), dq(0, 0.1))


def test_refuses_waypoint_beyond_joint_limit():
    env = Recorder()
    with SimArm(env=env) as arm:
        upper = arm.limits.upper[1]  # joint_2_r, +43.5°
        traj = smooth(np.zeros(7), dq(1, upper + 0.05), 3.0)
        msg = _refused(arm, env, traj, "position limit")
        assert "joint_2_r" in msg and "upper" in msg


def test_refuses_too_fast_segment():
    env = Recorder()
    with SimArm(env=env) as arm:
        traj = JointTrajectory([0, 0.5, 1.0], [np.zeros(7), dq(0, 1.0), dq(0, 2.0)])  # 2 rad/s
        assert arm.limits.velocity[0] > 2.0  # fine at full speed …
    with SimArm(env=env, speed_scale=0.5) as arm:  # … not at half speed
        msg = _refused(arm, env, traj, "velocity limit")
        assert "joint_1_r" in msg and "t=0.000" in msg


def test_refuses_too_large_acceleration():
    env = Recorder()
    with SimArm(env=env) as arm:
        # 2.5 rad/s is under the speed limit, but reaching it in one 0.1 s half-segment is not.
        traj = JointTrajectory([0, 0.2], [np.zeros(7), dq(3, 0.5)])
        msg = _refused(arm, env, traj, "acceleration limit")
        assert "joint_3_r" in msg
        # the same move over a smooth 1.5 s profile (peak 1.3 rad/s²) is fine
        arm.execute(smooth(np.zeros(7), dq(3, 0.5), 1.5))


def test_refuses_tcp_outside_workspace(arm0):
    q1 = dq(1, -0.8)
    z_start, z_end = arm0.tcp_pose(np.zeros(7))[2, 3], arm0.tcp_pose(q1)[2, 3]
    assert z_end > z_start + 0.1  # joint 2 lifts the arm
    floor = np.array([-5.0, -5.0, -5.0])
    env = Recorder()
    with SimArm(env=env, workspace=(floor, [5.0, 5.0, z_start + 0.05])) as arm:
        msg = _refused(arm, env, smooth(np.zeros(7), q1, 2.0), "workspace")
        assert "outside the box" in msg
    with SimArm(env=env, workspace=(floor, [5.0, 5.0, z_end + 0.2])) as arm:
        arm.execute(smooth(np.zeros(7), q1, 2.0))


def test_refuses_trajectory_not_starting_at_the_arm():
    env = Recorder()
    with SimArm(env=env) as arm:
        _refused(arm, env, smooth(dq(0, 0.1), dq(0, 0.3), 1.0), "starts")


def test_timeout_before_moving():
    env = Recorder()
    with SimArm(env=env) as arm:
        with pytest.raises(DeviceTimeout):
            arm.execute(smooth(np.zeros(7), dq(0, 0.2), 2.0), timeout=1.0)
        assert env.calls == []


# ---- contacts --------------------------------------------------------------------------


def test_contact_not_allowed_stops_the_arm_where_it_is():
    env = Recorder(contact_from_t=0.5)
    with SimArm(env=env) as arm:
        with pytest.raises(ContactDetected) as err:
            arm.execute(smooth(np.zeros(7), dq(0, 0.4), 1.0))
        assert [c.obj for c in err.value.contacts] == ["leaf_3"]
        t_stop, q_stop = env.calls[-1]
        assert t_stop == pytest.approx(0.5)
        np.testing.assert_allclose(arm.joint_positions(), q_stop)
        st = arm.status()
        assert st.state == DeviceState.READY and not st.moving
        assert [c.obj for c in st.contacts] == ["leaf_3"]


def test_allowed_contact_does_not_stop():
    env = Recorder(contact_from_t=0.5)
    with SimArm(env=env) as arm:
        tool = SimRingTool(arm=arm)
        with tool:
            st = arm.execute(smooth(np.zeros(7), dq(0, 0.4), 1.0), allowed_contacts=("leaf_3",))
            np.testing.assert_allclose(st.q, dq(0, 0.4))
            assert [c.link for c in tool.contacts()] == ["ring_tool"]


@pytest.mark.parametrize("rule, stops", [(("leaf_*",), False), (("ring_tool:leaf_*",), False),
                                         (("link_7_r:leaf_*",), True), (("stem*",), True)])
def test_allowed_contact_patterns(rule, stops):
    """Patterns on the object, or ``link:object``: "the tool may touch leaves" without names."""
    env = Recorder(contact_from_t=0.5)
    with SimArm(env=env) as arm:
        with SimRingTool(arm=arm):
            if stops:
                with pytest.raises(ContactDetected):
                    arm.execute(smooth(np.zeros(7), dq(0, 0.4), 1.0), allowed_contacts=rule)
            else:
                st = arm.execute(smooth(np.zeros(7), dq(0, 0.4), 1.0), allowed_contacts=rule)
                np.testing.assert_allclose(st.q, dq(0, 0.4))


def test_obstacle_world_stop_and_back_out():
    arm = SimArm()
    q1 = np.array([0.4, -0.3, 0.0, 0.2, 0.0, 0.3, 0.0])
    T_end = arm.tcp_pose(q1)
    assert np.linalg.norm(T_end[:3, 3] - arm.tcp_pose(np.zeros(7))[:3, 3]) > 0.05
    rim = T_end[:3, 3] + 0.029 * T_end[:3, 1]  # where the ring will be at the end
    leaf = PointCloudObstacle("leaf_7", rim + np.random.default_rng(2).normal(0, 0.003, (500, 3)))
    table = BoxObstacle("table", [-2, -2, -1.0], [2, 2, 0.0])
    arm.env = ObstacleEnvironment(arm, [leaf, table])
    with arm:
        with pytest.raises(ContactDetected) as err:
            arm.execute(smooth(np.zeros(7), q1, 2.0))
        assert {c.obj for c in err.value.contacts} == {"leaf_7"}
        q_stop = arm.joint_positions()
        assert not np.allclose(q_stop, q1)
        # backing out of the contact that stopped it is allowed (it only gets shallower)
        arm.execute(smooth(q_stop, np.zeros(7), 2.0))
        np.testing.assert_allclose(arm.joint_positions(), np.zeros(7))
        arm.execute(smooth(np.zeros(7), q1, 2.0), allowed_contacts=("leaf_7",))
        assert any(c.obj == "leaf_7" for c in arm.status().contacts)


# ---- contact geometry ------------------------------------------------------------------


def _segment_samples(p0, p1, n=20001):
    s = np.linspace(0, 1, n)[:, None]
    return p0 + s * (p1 - p0)


def test_capsule_points_distance_against_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(5):
        p0, p1 = rng.uniform(-0.2, 0.2, (2, 3))
        pts = rng.uniform(-0.4, 0.4, (300, 3))
        r = 0.03
        d, closest = capsule_points_distance(p0, p1, r, pts, point_radius=0.005)
        seg = _segment_samples(p0, p1)
        brute = np.sqrt(((pts[:, None, :] - seg[None, ::10, :]) ** 2).sum(-1)).min(axis=1)
        exact = segment_point_distances(p0, p1, pts)
        assert np.all(exact <= brute + 1e-12) and np.allclose(exact, brute, atol=1e-4)
        assert d == pytest.approx(brute.min() - r - 0.005, abs=1e-4)
        assert closest in pts


def test_capsule_vs_cylinder_and_box_against_brute_force():
    rng = np.random.default_rng(4)
    cyl = CylinderObstacle("pot", (0.1, -0.05), 0.06, 0.0, 0.12)
    box = BoxObstacle("table", [-0.3, -0.2, -0.05], [0.3, 0.2, 0.0])
    for solid in (cyl, box):
        for _ in range(20):
            p0, p1 = rng.uniform(-0.5, 0.5, (2, 3))
            d, point = capsule_solid_distance(p0, p1, 0.02, solid)
            brute = solid.sdf(_segment_samples(p0, p1)).min() - 0.02
            assert d == pytest.approx(brute, abs=2e-5)
            assert solid.sdf(point) <= 1e-9  # the reported point is on/in the solid
    # analytic cases: a segment through the pot's axis, and one hovering above the table
    d, _ = capsule_solid_distance([0.1, -0.05, 0.06], [0.1, 0.5, 0.06], 0.02, cyl)
    assert d == pytest.approx(-(0.06 + 0.02), abs=1e-6)  # axis point: 0.06 from side and caps
    d, _ = capsule_solid_distance([-0.1, 0, 0.05], [0.1, 0, 0.08], 0.01, box)
    assert d == pytest.approx(0.04, abs=1e-6)


def test_cylinder_sdf_against_surface_samples():
    cyl = CylinderObstacle("stem", (0.0, 0.0), 0.05, 0.0, 0.2)
    th, z = np.meshgrid(np.linspace(0, 2 * np.pi, 721), np.linspace(0, 0.2, 201))
    side = np.stack([0.05 * np.cos(th), 0.05 * np.sin(th), z], -1).reshape(-1, 3)
    rr, tt = np.meshgrid(np.linspace(0, 0.05, 51), np.linspace(0, 2 * np.pi, 361))
    disc = np.stack([rr * np.cos(tt), rr * np.sin(tt), 0 * rr], -1).reshape(-1, 3)
    surf = np.concatenate([side, disc, disc + [0, 0, 0.2]])
    rng = np.random.default_rng(5)
    for p in rng.uniform(-0.2, 0.4, (10, 3)):
        if cyl.sdf(p) > 0:
            assert cyl.sdf(p) == pytest.approx(np.linalg.norm(surf - p, axis=1).min(), abs=1e-3)


def test_capsule_contacts_one_per_pair_deepest_first():
    caps = [
        ("ring_tool", np.array([0.0, 0, 0.01]), np.array([0.1, 0, 0.01]), 0.02),
        ("ring_tool", np.array([0.0, 0, 0.005]), np.array([0.1, 0, 0.005]), 0.02),
        ("link_7_r", np.array([0.0, 0, 0.5]), np.array([0.1, 0, 0.5]), 0.04),
    ]
    table = BoxObstacle("table", [-1, -1, -0.1], [1, 1, 0.0])
    leaf = PointCloudObstacle("leaf", [[0.05, 0.0, 0.52], [3.0, 3.0, 3.0]], radius=0.001)
    got = capsule_contacts(caps, [table, leaf])
    assert [(c.link, c.obj) for c in got] == [("link_7_r", "leaf"), ("ring_tool", "table")]
    assert got[1].depth == pytest.approx(0.015, abs=1e-6)
    assert got[0].depth == pytest.approx(0.04 + 0.001 - 0.02, abs=1e-6)
    assert capsule_contacts(caps, [PointCloudObstacle("far", [[5, 5, 5]])]) == []


def test_early_out_matches_brute_force_and_is_fast(arm0):
    q = np.zeros(7)
    caps = arm0.link_capsules(q)
    c = arm0.tcp_pose(q)[:3, 3]
    rng = np.random.default_rng(6)
    cloud = PointCloudObstacle("leaf", c + rng.normal(0, 0.05, (2000, 3)), radius=0.002)
    got = {(x.link, x.obj): x.depth for x in capsule_contacts(caps, [cloud])}
    want = {}
    for link, p0, p1, r in caps:
        d, _ = capsule_points_distance(p0, p1, r, cloud.points, 0.002)
        if d < 0:
            want[(link, "leaf")] = max(want.get((link, "leaf"), 0.0), -d)
    assert got.keys() == want.keys() and len(got) > 0
    for k in got:
        assert got[k] == pytest.approx(want[k], abs=1e-9)
    best = np.inf
    for _ in range(30):
        t0 = time.perf_counter()
        capsule_contacts(caps, [cloud])
        best = min(best, time.perf_counter() - t0)
    assert best < 5e-3  # ~1 ms on a desktop core; loose for shared CI machines
