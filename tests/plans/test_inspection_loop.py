import dataclasses
import json
from dataclasses import dataclass

import numpy as np
import pytest
from test_inspection_fixtures import (
    INTR,
    Motion,
    facing_coverage,
    registration_at_site,
    tiny_twin,
)

from drivers.interfaces import Contact, ContactDetected, SafetyViolation
from plans import primitives as P
from plans.inspection_loop import InspectionStateError, LeafInspection
from plans.inspection_policy import InspectionContext, PolicySettings, Skip


@dataclass
class Measured:
    coverage: float
    notes: tuple = ()
    fitted_angle: float | None = None


class FakeDevices:
    """Turntable, arm, camera that record what they are told; the plate refuses to turn
    unless the arm is parked, the arm refuses a trajectory not starting where it stands."""

    def __init__(self, q_park, contact_on=None):
        self.q = np.array(q_park, float)
        self.q_park = np.array(q_park, float)
        self.log: list = []
        self.contact_on = contact_on  # segment length to fail on (the lift's)

    def __call__(self, device, method, *args, **kwargs):
        self.log.append((device, method))
        if (device, method) == ("turntable", "rotate_to"):
            if np.max(np.abs(self.q - self.q_park)) > 1e-6:
                raise SafetyViolation("turntable", "arm not parked")
            return float(args[0]) + 1e-4
        if (device, method) == ("arm", "joint_positions"):
            return self.q.copy()
        if (device, method) == ("arm", "execute"):
            traj = args[0]
            if np.max(np.abs(traj.positions[0] - self.q)) > 1e-3:
                raise SafetyViolation("arm", "trajectory does not start at the arm")
            if self.contact_on is not None and len(traj.times) == self.contact_on:
                k = len(traj.positions) // 2
                self.q = traj.positions[k].copy()
                self.contact_on = None
                raise ContactDetected("arm", "contact at step k",
                                      [Contact("ring", "leaf-9", 0.001)])
            self.q = traj.positions[-1].copy()
            self.log[-1] += (tuple(kwargs.get("allowed_contacts", ())),)
            return None
        if (device, method) == ("camera", "capture"):
            @dataclass
            class F:
                image: np.ndarray
            return F(np.zeros((INTR.height, INTR.width, 3), np.uint8))
        raise AssertionError(f"unexpected call {device}.{method}")


@pytest.fixture()
def ctx_factory(station_cfg, site, robot, limits, home):
    def make(measures):
        reg, T_base_cam = registration_at_site(station_cfg, site)
        it = iter(measures)
        st = PolicySettings(n_angles=3, betas_deg=(20.0, 40.0), phi_factors=(1.0,),
                            max_placements=4, time_budget_s=60.0)
        return InspectionContext(tiny_twin(), reg, T_base_cam, INTR, site, robot, limits, home,
                                 settings=st, predict=facing_coverage, motion=Motion,
                                 measure=lambda img, pred, **k: Measured(next(it)))
    return make


@pytest.mark.slow
def test_a_slip_tries_another_pose_first_and_a_second_one_the_next_hinge(ctx_factory, home):
    ctx = ctx_factory([0.0, 0.0, 0.0])
    base = ctx.predict
    ctx.predict = lambda *a, **k: dataclasses.replace(base(*a, **k), rest_coverage=0.0)
    li = LeafInspection(ctx, 4, "auto", threshold=0.75, attempts=3)
    assert len(P.leaf_model(ctx.twin, 4).hinges) == 2
    dev = FakeDevices(home)
    hinges = []
    r = li.choose()
    while not isinstance(r, Skip):
        li.align(dev, "turntable")
        li.position(dev, "arm")
        li.manipulate(dev, "arm")
        li.capture(dev, "camera")
        li.retract(dev, "arm")
        hinges.append(li.choice.candidate.hinge)
        if not li.adjust(0.0):  # measured at rest: the leaf slipped off the ring
            break
        r = li.choice
    assert hinges[:2] == [0, 0]  # the first slip: another θ / ring pose, the same hinge
    placements = [P.ToolPlacement.from_json(h["params"]["placement"]) for h in li.history]
    # the ring's place on the blade it slipped from is not used again, at any θ (nor with
    # only another stand-off)
    assert all(a.on_blade() != b.on_blade() for i, a in enumerate(placements)
               for b in placements[:i])
    assert li._hinge == 1  # the second: the next hinge hypothesis
    back = LeafInspection.from_json(ctx, json.loads(json.dumps(li.to_json(), default=float)))
    assert back._hinge == 1 and back._slips == 0 and back._avoid == li._avoid
    assert (None, placements[0]) in back._avoid


@pytest.mark.slow
def test_closed_loop_retries_below_threshold_and_parks_between(ctx_factory, home):
    ctx = ctx_factory([0.2, 0.9])
    li = LeafInspection(ctx, 4, "auto", threshold=0.75, attempts=3)
    dev = FakeDevices(home)
    with pytest.raises(InspectionStateError):
        li.position(dev, "arm")  # before choose/align
    out = li.run(dev, "turntable", "arm", "camera")
    assert out["outcome"] == "observed" and len(out["history"]) == 2
    assert [h["measured_coverage"] for h in out["history"]] == [0.2, 0.9]
    p1, p2 = (h["params"] for h in out["history"])
    assert p1 != p2  # the retry changed π
    np.testing.assert_allclose(dev.q, home, atol=1e-9)  # parked at the end
    executes = [e for e in dev.log if e[1] == "execute"]
    # only the segments that touch the target may make contact, and then only the tool, on a leaf
    assert {e[2] for e in executes} == {(), ("ring_tool:leaf-*",)}
    assert sum(e[1] == "rotate_to" for e in dev.log) == 2
    # resumable: the state goes through JSON and back, plan and all
    back = LeafInspection.from_json(ctx, json.loads(json.dumps(out, default=float)))
    assert back.outcome == "observed" and len(back.history) == 2
    # the first attempt fell short of its prediction: its (θ, placement) is not used again
    th1 = round(out["history"][0]["params"]["theta_rad"], 6)
    pl1 = P.ToolPlacement.from_json(out["history"][0]["params"]["placement"])
    assert (th1, pl1) in li._avoid and back._avoid == li._avoid
    np.testing.assert_allclose(back.choice.plan.segments[0].trajectory.positions,
                               li.choice.plan.segments[0].trajectory.positions)


@pytest.mark.slow
def test_short_of_the_threshold_at_the_largest_turn_tries_it_from_elsewhere(
        station_cfg, site, robot, limits, home):
    """The leaf moved as predicted and showed too little, and no bigger turn is allowed: the
    next attempt makes the same turn from another ring place or plate angle."""
    reg, T_base_cam = registration_at_site(station_cfg, site)
    st = PolicySettings(n_angles=3, betas_deg=(40.0,), phi_factors=(1.0,), max_placements=4,
                        time_budget_s=60.0)
    ctx = InspectionContext(tiny_twin(), reg, T_base_cam, INTR, site, robot, limits, home,
                            settings=st, predict=facing_coverage, motion=Motion,
                            measure=lambda img, pred, **k: Measured(pred.coverage))
    li = LeafInspection(ctx, 4, "auto", threshold=0.99, attempts=2)
    dev = FakeDevices(home)
    li.choose()
    first = li.choice.params
    li.align(dev, "turntable")
    li.position(dev, "arm")
    li.manipulate(dev, "arm")
    rec = li.capture(dev, "camera")
    li.retract(dev, "arm")
    assert rec["measured_coverage"] < 0.99
    assert li.adjust(rec)  # a retry, though no β above 40° is in the set
    second = li.choice.params
    assert abs(second.beta) == pytest.approx(abs(first.beta))
    assert (round(second.theta, 6), second.placement) != (round(first.theta, 6),
                                                          first.placement)


def test_unexpected_contact_backs_out_to_park_and_reports(ctx_factory, home):
    ctx = ctx_factory([0.9])
    li = LeafInspection(ctx, 4, "auto")
    li.choose()
    lift = next(s for s in li.choice.plan.segments if s.name == "lift")
    dev = FakeDevices(home, contact_on=len(lift.trajectory.times))
    li.align(dev, "turntable", arm="arm")
    li.position(dev, "arm")
    with pytest.raises(ContactDetected):
        li.manipulate(dev, "arm")
    assert li.outcome == "stopped"
    assert li.history[-1]["stopped"]["segment"] == "lift"
    assert li.history[-1]["back_out"] == ["backed out to the start pose"]
    np.testing.assert_allclose(dev.q, home, atol=1e-6)


def test_one_attempt_means_no_retry(ctx_factory, home):
    ctx = ctx_factory([0.1])
    li = LeafInspection(ctx, 4, "auto", attempts=1)
    out = li.run(FakeDevices(home), "turntable", "arm", "camera")
    assert out["outcome"] == "below_threshold" and len(out["history"]) == 1
    with pytest.raises(ValueError):
        LeafInspection(ctx, 4, threshold=0.0)


@pytest.mark.slow
def test_a_turn_fitted_to_the_image_moves_the_hinge_planned_under_next(ctx_factory, home):
    """The image shows the leaf turned as if hinged 2 cm beyond the twin's petiole start (the
    twin's hinge lies nearer the blade than the true attachment): the retry is planned about
    the hinge, on the line from the blade base through the petiole start, at which the leaf
    would rest on the executed press at that turn."""
    from plans.inspection_loop import HINGE_STEP
    from plans.inspection_policy import rest_contact_of

    ctx = ctx_factory([0.2, 0.9])
    li = LeafInspection(ctx, 4, "auto", threshold=0.75, attempts=3)
    dev = FakeDevices(home)
    li.choose()
    for step in (li.align, li.position, li.manipulate):
        step(dev, "turntable" if step == li.align else "arm")
    leaf = P.leaf_model(ctx.twin, 4)
    base, start = leaf.hinges[-1], leaf.hinges[0]
    u = (start - base) / np.linalg.norm(start - base)
    true_hinge = start + 0.02 * u
    ch = li.choice
    T_tcp, T_start, path = li._press_poses()
    turn = rest_contact_of(ctx, dataclasses.replace(leaf, hinge=true_hinge), ch.candidate,
                           ch.params.placement.side, T_tcp, T_start, path).turn
    assert abs(turn - ch.rest_turn) > np.radians(4)  # the twin's hinge explains it badly
    ctx.measure = lambda img, pred, **k: dataclasses.replace(Measured(0.2), fitted_angle=turn)
    li.capture(dev, "camera")
    li.retract(dev, "arm")
    assert li.adjust(0.2)
    assert li._hinge == len(leaf.hinges) and li.choice.candidate.hinge == len(leaf.hinges)
    assert np.linalg.norm(li._fitted_hinge - true_hinge) <= 2 * HINGE_STEP
    refit = li.history[0]["refitted_hinge"]
    assert refit["turn_error_deg"][1] < refit["turn_error_deg"][0]
    back = LeafInspection.from_json(ctx, json.loads(json.dumps(li.to_json(), default=float)))
    np.testing.assert_allclose(back._fitted_hinge, li._fitted_hinge)


def _transit_and_goal(li):
    return [np.asarray(s.trajectory.positions) for s in li.choice.plan.segments]


@pytest.mark.slow
def test_a_leafs_plan_does_not_depend_on_what_was_planned_before(ctx_factory, home, robot):
    """The planning's random streams restart per attempt: draws made in between (another
    leaf's IK restarts and OMPL samples) leave the plan as it was; and a motion made is not
    planned again."""
    first = LeafInspection(ctx_factory([0.9]), 4, "auto")
    first.choose()
    ctx = ctx_factory([0.9])
    ctx.planning.ik.rng.random(1000)
    rng = np.random.default_rng(3)
    for _ in range(3):  # OMPL plans between random free configurations draw samples
        q0, q1 = (rng.uniform(robot.lower, robot.upper) for _ in range(2))
        try:
            ctx.planning.planner._ompl(q0, q1, frozenset())
        except Exception:
            pass
    again = LeafInspection(ctx, 4, "auto")
    again.choose()
    a, b = _transit_and_goal(first), _transit_and_goal(again)
    assert [len(x) for x in a] == [len(x) for x in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-9)
    # a motion made is not made again, even where nothing else excludes it (another hinge
    # hypothesis made the same θ, ring place and press a new candidate on the bench)
    k = again.choice.motion_key
    assert k is not None and k == first.choice.motion_key
    third = LeafInspection(ctx, 4, "auto")
    third._made = {k}
    third.choose()
    assert third.choice.motion_key != k
    back = LeafInspection.from_json(ctx, json.loads(json.dumps(third.to_json(), default=float)))
    assert back._made == {k} and back.choice.motion_key == third.choice.motion_key
