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
