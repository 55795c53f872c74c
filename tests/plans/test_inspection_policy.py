import numpy as np
import pytest
from test_inspection_fixtures import (
    INTR,
    Motion,
    facing_coverage,
    registration_at_site,
    tiny_twin,
)

from plans.inspection_policy import InspectionContext, PolicySettings, Skip, candidates, choose
from plans.primitives import alignment_angle, alignment_error, hidden_side, leaf_model


def make_ctx(station_cfg, site, robot, limits, home, twin=None, **kw):
    reg, T_base_cam = registration_at_site(station_cfg, site)
    st = PolicySettings(n_angles=3, betas_deg=(20.0, 40.0), phi_factors=(1.0,),
                        max_placements=4, time_budget_s=60.0, **kw)
    return InspectionContext(twin or tiny_twin(), reg, T_base_cam, INTR, site, robot, limits,
                             home, settings=st, predict=facing_coverage, motion=Motion,
                             measure=lambda *a, **k: None)


def test_auto_takes_the_best_predicted_plannable_candidate(station_cfg, site, robot, limits,
                                                           home):
    ctx = make_ctx(station_cfg, site, robot, limits, home)
    ch = choose(ctx, 4, "auto")
    assert not isinstance(ch, Skip), ch
    lf = leaf_model(ctx.twin, 4)
    # the side aimed at is the one hidden at the chosen θ; the primitive shows that side
    assert ch.side == hidden_side(lf, ctx.T_cam_plant(ch.params.theta))
    assert ch.params.primitive == ("lift" if ch.side == "underside" else "push")
    assert ch.params.placement.side == ("below" if ch.params.primitive == "lift" else "above")
    # the choice is the best prediction among all candidates that plan: none ranked above it
    # was plannable here, and its prediction is what the predictor says for its π
    ranked = candidates(ctx, lf, "auto")
    assert ch.predicted_coverage == pytest.approx(next(
        p.coverage for c, p in ranked if c.key() == ch.candidate.key()))
    assert ch.predicted_coverage >= ranked[-1][0].predicted
    dth = min(alignment_error(ctx.registration, lf, ch.params.theta, t) for t in (False, True))
    assert dth <= ctx.settings.eps + 1e-9
    names = [s.name for s in ch.plan.segments]
    assert names[0] == "transit" and ch.params.primitive in names and names[-1] == "park"
    assert ch.plan.meta["theta_rad"] == pytest.approx(ch.params.theta)


def test_paper_mode_is_the_heuristic_planned_the_same_way(station_cfg, site, robot, limits,
                                                          home):
    # at 15 cm the paper's stand-off 5 cm under the centre is in the pot: skipped, where the
    # searched pose set found a plan (test above)
    r = choose(make_ctx(station_cfg, site, robot, limits, home), 4, "paper")
    assert isinstance(r, Skip) and "pot" in str(r.details["examples"])
    ctx = make_ctx(station_cfg, site, robot, limits, home, twin=tiny_twin(leaf_height=0.18))
    ch = choose(ctx, 4, "paper")
    assert not isinstance(ch, Skip), ch
    lf = leaf_model(ctx.twin, 4)
    assert ch.params.theta == pytest.approx(alignment_angle(ctx.registration, lf))
    m = ch.params.manipulation
    assert m.path == "line" and 0.65 * lf.length <= m.d <= 0.9 * lf.length
    assert ch.params.placement.offset == 0.0 and ch.params.placement.tilt == 0.0


def test_a_leaf_no_plan_reaches_is_skipped_with_the_reason(station_cfg, site, robot, limits,
                                                           home):
    far = tiny_twin(reach=0.9)  # a leaf 90 cm from the stem: beyond the arm
    ctx = make_ctx(station_cfg, site, robot, limits, home, twin=far)
    r = choose(ctx, 4, "auto")
    assert isinstance(r, Skip)
    assert "no collision-free plan" in r.reason and r.details["errors"]
    with pytest.raises(ValueError, match="mode"):
        choose(ctx, 4, "sideways")


def test_a_lift_comes_from_the_side_its_blade_point_moves_away_from(station_cfg, site, robot,
                                                                    limits, home):
    from dataclasses import replace

    from plans.inspection_policy import placements_for
    from plans.primitives import push_ratio, ring_side

    ctx = make_ctx(station_cfg, site, robot, limits, home)
    lf = leaf_model(ctx.twin, 4)
    th = alignment_angle(ctx.registration, lf)
    T = ctx.set_angle(th)
    # the tiny twin's hinge is behind the blade in its plane: every lift from below
    below = placements_for(ctx, lf.transformed(T), "auto", "lift", th)
    assert below and {p.side for p in below} == {"below"}
    # the same blade on a petiole rising to it from a hinge 5 cm straight under its centre: a
    # ring below the blade's base half would follow the lift's arc DOWN, away from the blade —
    # those points are lifted from above; those tipward of the hinge's foot from below; none
    # where the point's motion is nearly along the blade (it would slide, not turn)
    hang = replace(lf, hinge=lf.centre - 0.05 * lf.normal).transformed(T)
    places = placements_for(ctx, hang, "auto", "lift", th)
    assert {p.side for p in places} == {"below", "above"}
    for p in places:
        assert p.side == ring_side(hang, "lift", p.offset, p.across)
        assert push_ratio(hang, p.offset, p.across) >= ctx.settings.min_push_ratio
    assert all((p.side == "above") == (p.offset < 0) for p in places)
    assert not [p for p in places if abs(p.offset) < 1e-9]  # over the hinge's foot: slides


def test_candidates_predicted_to_show_nothing_are_not_planned(station_cfg, site, robot,
                                                              limits, home):
    from dataclasses import replace as _replace

    from plans.inspection_policy import placements_for

    ctx = make_ctx(station_cfg, site, robot, limits, home)
    lf = leaf_model(ctx.twin, 4)
    best = candidates(ctx, lf, "auto")[0][0]
    th = round(best.theta, 6)

    def one_angle(twin, leaf_id, motion, T_cam_plant, intr, side, **kw):
        p = facing_coverage(twin, leaf_id, motion, T_cam_plant, intr, side)
        at = abs(T_cam_plant - ctx.T_cam_plant(best.theta)).max() < 1e-9
        return _replace(p, coverage=p.coverage if at else 0.01)  # elsewhere: next to nothing

    ctx.predict = one_angle
    # every ring pose at the one angle that shows something is ruled out (as after slips):
    # the others are predicted at 0.01 < min_predicted and must not be planned instead
    lw = lf.transformed(ctx.set_angle(best.theta))
    avoid = {(th, p) for kind in ("lift", "push")
             for p in placements_for(ctx, lw, "auto", kind, best.theta)}
    r = choose(ctx, 4, "auto", avoid=frozenset(avoid))
    assert isinstance(r, Skip), r
    assert choose(ctx, 4, "auto").params.theta == pytest.approx(best.theta)  # else it plans



def test_a_ring_place_the_leaf_slipped_off_is_not_planned_at_any_angle(station_cfg, site, robot,
                                                                     limits, home):
    from dataclasses import replace as _replace

    ctx = make_ctx(station_cfg, site, robot, limits, home)
    first = choose(ctx, 4, "auto")
    pl = first.params.placement
    # slipped there: not at that θ, nor at another, nor with only another stand-off
    other = _replace(pl, standoff=pl.standoff + 0.01)
    again = choose(ctx, 4, "auto", avoid=frozenset({(None, other)}))
    assert not isinstance(again, Skip), again
    assert again.params.placement.on_blade() != pl.on_blade()


def test_a_placement_preferred_from_another_primitive_is_not_reused(station_cfg, site, robot,
                                                                    limits, home, monkeypatch):
    """A retry keeps the placement that planned at a θ (``prefer``); one a push used (ring above
    the blade) must not be tried first for a lift at that θ: the ring would rise away from it
    (seen in a main-job run: a push, then a "lift" from the same pose above the blade)."""
    import plans.inspection_policy as policy

    ctx = make_ctx(station_cfg, site, robot, limits, home)
    lf = leaf_model(ctx.twin, 4)
    first = choose(ctx, 4, "lift")
    assert not isinstance(first, Skip), first
    th = first.params.theta
    lw = lf.transformed(ctx.set_angle(th))
    pushed = policy.placements_for(ctx, lw, "auto", "push", th)[0]
    assert pushed.side == "above"
    tried, plan = [], policy.plan_primitives

    def recording(pctx, leaf, places, *a, **kw):
        tried.extend(places)
        return plan(pctx, leaf, places, *a, **kw)

    monkeypatch.setattr(policy, "plan_primitives", recording)
    ch = choose(ctx, 4, "lift", prefer={round(th, 6): pushed})
    assert not isinstance(ch, Skip), ch
    assert tried and pushed not in tried
    assert {p.side for p in tried} == {"below"}  # the tiny twin's lifts all come from below


def _tool_at_press_end(ctx, ch):
    """The TCP at the end of the chosen plan's press, in the plant frame (what the camera
    sees the tool at)."""
    import numpy as np

    press = next(s for s in ch.plan.segments if s.name in ("lift", "push"))
    T_world_tcp = ctx.robot.fk(press.trajectory.positions[-1])
    return np.linalg.inv(ctx.T_world_plant(ch.params.theta)) @ T_world_tcp


def test_the_tool_view_share_agrees_with_the_predictor_casting_the_tool(station_cfg, site):
    """ToolView's cheap share (rays to the camera against the tool's capsules) against the
    coverage predictor's own ray cast with the tool in the scene, at tool poses from under the
    blade's centre with the handle across it to one whose handle leaves the blade at once."""
    import numpy as np

    from plans.coverage import LeafMotion, predict_coverage, ring_tool_parts
    from plans.inspection_policy import ToolView
    from plans.primitives import ToolPlacement, contact_pose

    reg, _ = registration_at_site(station_cfg, site)
    twin = tiny_twin()
    lf = leaf_model(twin, 4)
    th = alignment_angle(reg, lf, toward=True)  # the tip toward the lens: a lift shows it all
    T_cam = reg.T_cam_plant(th)
    beta = np.radians(40.0)
    motion = LeafMotion(lf.hinge, lf.hinge_axis, beta)
    moved = lf.transformed(motion.transform())
    side = hidden_side(lf, T_cam)
    bare = predict_coverage(twin, 4, motion, T_cam, INTR, side, masks=False).coverage
    assert bare > 0.5
    view = ToolView(twin, 4, motion, T_cam, side)
    shares = []
    for across, heading in ((0.0, 0.0), (0.0, np.pi / 2), (0.02, -np.pi / 2), (-0.02, np.pi),
                            (0.01, 3 * np.pi / 4)):
        T_tcp = contact_pose(moved, ToolPlacement("below", 0.0, across=across,
                                                  heading=heading), moved.axis)
        T_tcp[:3, 3] -= 0.002 * moved.normal  # the ring just under the blade
        share = view.hidden_share(T_tcp)
        exact = predict_coverage(twin, 4, motion, T_cam, INTR, side, masks=False,
                                 tool_parts_W=ring_tool_parts(T_tcp)).coverage
        assert bare * (1 - share) == pytest.approx(exact, abs=0.03), (across, heading)
        shares.append(share)
    assert max(shares) - min(shares) > 0.1  # where the tool is held matters


def test_the_ring_pose_is_chosen_with_the_tool_in_the_cameras_view(station_cfg, site, robot,
                                                                   limits, home, monkeypatch):
    """The pose planned first, blind to the tool (view_weight 0: the ranking's first) and with
    the tool priced: held where the priced choice puts it, the tool hides less of the revealed
    side — by the coverage predictor's own cast with the tool at the press's end.  (Planning is
    recorded and refused, so only the choice of pose is timed.)"""
    import numpy as np

    import plans.inspection_policy as policy
    from plans.coverage import LeafMotion, predict_coverage, ring_tool_parts
    from plans.errors import NoPathError
    from plans.primitives import contact_pose

    def first_tried(**kw):
        ctx = make_ctx(station_cfg, site, robot, limits, home, candidates_planned=1, **kw)
        ctx.settings.n_angles = 1  # θ* and the tip-toward-the-lens one: fewer poses to rank
        ctx.settings.tilts_deg = (0.0,)
        tried = []

        def refuse(pctx, leaf, places, manip, *a, meta=None, **k):
            tried.append((leaf, places[0], manip, meta["theta_rad"]))
            raise NoPathError("recorded, not planned")

        monkeypatch.setattr(policy, "plan_primitives", refuse)
        r = choose(ctx, 4, "auto")
        assert isinstance(r, Skip) and tried, r
        lw, pl, manip, th = tried[0]
        toward = lw.centre - ctx.planning.shoulder()
        toward[2] = 0.0
        T_end = manip.poses(lw, contact_pose(lw, pl, toward), pl.offset)[-1]
        T_plant_tcp = np.linalg.inv(ctx.T_world_plant(th)) @ T_end
        lf = leaf_model(ctx.twin, 4)
        beta = manip.leaf_angle(lw, pl.offset)
        m = LeafMotion(lf.hinge, lf.hinge_axis, beta)
        side = hidden_side(lf, ctx.T_cam_plant(th))
        kw = dict(masks=False)
        bare = predict_coverage(ctx.twin, 4, m, ctx.T_cam_plant(th), INTR, side, **kw).coverage
        held = predict_coverage(ctx.twin, 4, m, ctx.T_cam_plant(th), INTR, side,
                                tool_parts_W=ring_tool_parts(T_plant_tcp), **kw).coverage
        return bare, held, pl

    bare_b, blind, pl_b = first_tried(view_weight=0.0)
    bare_s, seen, pl_s = first_tried()
    assert bare_b > 0.5 and bare_s > 0.5
    assert seen > blind + 0.05, (blind, seen, pl_b, pl_s)



def test_a_held_ring_pose_is_priced_for_the_leaf_turning_further_than_planned(station_cfg, site):
    """The leaf turns past β (bench: 0.85-1.78 × β, median 1.12), and turned further it can
    slide behind the held ring.  The pose's price is the predictor's own cast with the tool
    there averaged over β and overshoot × β (within 0.03, as ToolView's share is), not the
    cast at β alone — on a tool pose where the two differ by more than 0.1."""
    import numpy as np

    from plans.coverage import LeafMotion, predict_coverage, ring_tool_parts
    from plans.inspection_policy import ToolView, held_coverage
    from plans.primitives import ToolPlacement, contact_pose

    reg, _ = registration_at_site(station_cfg, site)
    twin = tiny_twin(0.12, 0.09)
    lf = leaf_model(twin, 4)
    th = alignment_angle(reg, lf, toward=True)
    T_cam = reg.T_cam_plant(th)
    side = hidden_side(lf, T_cam)
    beta, over = np.radians(40.0), 1.25
    at = {b: LeafMotion(lf.hinge, lf.hinge_axis, b) for b in (beta, over * beta)}
    moved = lf.transformed(at[beta].transform())
    T_tcp = contact_pose(moved, ToolPlacement("below", 0.018, heading=3 * np.pi / 2),
                         moved.axis)
    T_tcp[:3, 3] -= 0.002 * moved.normal
    tool = ring_tool_parts(T_tcp)

    def cast(b, **kw):
        return predict_coverage(twin, 4, at[b], T_cam, INTR, side, masks=False, **kw).coverage

    bare, bare_o = cast(beta), cast(over * beta)
    held, held_o = cast(beta, tool_parts_W=tool), cast(over * beta, tool_parts_W=tool)
    assert held - held_o > 0.1  # turned further, the leaf goes behind the ring
    view, view_o = ToolView(twin, 4, at[beta], T_cam, side), ToolView(
        twin, 4, at[over * beta], T_cam, side)
    priced = held_coverage(bare, view, (view_o, bare_o), T_tcp)
    assert priced == pytest.approx(0.5 * (held + min(bare_o, bare) / bare_o * held_o), abs=0.03)
    assert held_coverage(bare, view, None, T_tcp) == pytest.approx(held, abs=0.03)
    assert priced < held - 0.05


def test_no_leaf_turn_past_the_limit_is_planned(station_cfg, site, robot, limits, home):
    # a brittle species' recipe lowers the limit (max_leaf_turn_deg): the 40° candidates go,
    # and the chosen plan's turn, as pressed and as predicted resting on the tool, stays within
    ctx = make_ctx(station_cfg, site, robot, limits, home)
    lf = leaf_model(ctx.twin, 4)
    assert {round(abs(np.degrees(c.beta))) for c, _ in candidates(ctx, lf, "auto")} == {20, 40}
    low = make_ctx(station_cfg, site, robot, limits, home, max_beta_deg=30.0)
    assert {round(abs(np.degrees(c.beta))) for c, _ in candidates(low, lf, "auto")} == {20}
    ch = choose(low, 4, "auto")
    assert not isinstance(ch, Skip), ch
    assert abs(np.degrees(ch.params.beta)) <= 30.0 + 1e-9
    assert ch.rest_turn is None or abs(np.degrees(ch.rest_turn)) <= 30.0 + 1e-6
