import numpy as np
import pytest
from test_primitives import _flat_leaf

from plans.leaf_rest import STEP, resting_contact, resting_turn, tool_points
from plans.primitives import ring_side


def _blade():
    """A flat 14 × 9 cm elliptic blade in the xy plane, centre at the origin, q along +x, its
    hinge 8 cm behind the centre on the x axis (a lift turns it about −y: the tip up)."""
    return _flat_leaf(0.14, 0.09, n=80)


def _tcp(x=0.0, z=0.0):
    """The ring parallel to the blade, centred at (x, 0, z), its handle along +x (away from the
    hinge: a handle run toward the hinge over the blade would bind near it)."""
    T = np.diag([-1.0, -1.0, 1.0, 1.0])
    T[:3, 3] = [x, 0.0, z]
    return T


def _expected(depth, lever):
    """The turn (rad) that lowers the blade under the tube point nearest the hinge by
    ``depth`` (the search finds it to within its step and TOL)."""
    return np.arcsin(depth / lever)


def test_tool_points_are_the_tube_centre_line_and_the_handle_axis():
    P_, rad = tool_points(_tcp())
    ring = rad == 0.004
    np.testing.assert_allclose(np.linalg.norm(P_[ring], axis=1), 0.029)
    assert (P_[~ring, 0] >= 0.033 - 1e-9).all() and (rad[~ring] == 0.006).all()


@pytest.mark.parametrize("kind,sign", [("push", -1.0), ("lift", 1.0)])
def test_a_ring_laid_in_the_blade_turns_it_until_the_tube_clears_it(kind, sign):
    """The contact pose puts the tube's centre line on the blade: resting on it the leaf turns
    away by the tube radius at the tube point nearest the hinge (29 mm before the centre,
    51 mm from the hinge)."""
    turn = resting_turn(_blade(), _tcp(), kind)
    assert sign * turn == pytest.approx(_expected(0.004, 0.051), abs=STEP)


def test_a_ring_pressed_further_turns_the_leaf_further():
    turn = resting_turn(_blade(), _tcp(z=-0.010), "push")  # 10 mm into the blade from above
    r = np.hypot(0.051, 0.010)  # the tube point nearest the hinge, 10 mm under the blade
    assert -turn == pytest.approx(np.arctan(0.010 / 0.051) + _expected(0.004, r), abs=STEP)
    assert -turn > np.radians(12)


def test_a_tool_that_does_not_reach_the_blade_leaves_it_at_rest():
    assert resting_turn(_blade(), _tcp(z=0.010), "push") == 0.0  # 10 mm above, pushing down
    assert resting_turn(_blade(), _tcp(z=-0.010), "lift") == 0.0  # 10 mm below, lifting
    assert resting_turn(_blade(), _tcp(x=0.20), "push") == 0.0  # beyond the tip


def test_tool_points_on_the_far_side_on_the_way_in_do_not_push():
    """A lift whose stand-off pose is above the blade never gets under it: nothing pushes."""
    lf = _blade()
    assert resting_turn(lf, _tcp(), "lift", T_start=_tcp(z=0.03)) == 0.0
    assert resting_turn(lf, _tcp(), "lift", T_start=_tcp(z=-0.03)) > 0.0


def test_a_lift_from_above_turns_a_leaf_hanging_from_a_hinge_beyond_the_ring():
    """A drooping leaf whose hinge projects tipward of the ring (ring_side: a lift comes from
    above) rests on the ring above it turned up, by the tube radius at the tube point nearest
    the hinge along q (9.1 cm behind it, 5 cm up: its normal rate).  Judged from below, as
    before, a ring coming in from above never touched it: turn 0, predicted coverage 0 (the
    bench's alocasia leaf 102: 0.00 predicted and measured, 0.95 true)."""
    from dataclasses import replace

    lf = replace(_blade(), hinge=np.array([0.12, 0.0, 0.05]))
    T, T_in = np.eye(4), np.eye(4)  # the handle toward the base, away from the hinge
    T_in[2, 3] = 0.03
    assert ring_side(lf, "lift", 0.0) == "above"
    rc = resting_contact(lf, T, "lift", side="above", T_start=T_in)
    assert rc.turn == pytest.approx(np.arcsin(0.004 / 0.091), abs=STEP) and rc.held
    assert resting_turn(lf, T, "lift", T_start=T_in) == 0.0  # the paper's side: below
    with pytest.raises(ValueError, match="side"):
        resting_turn(lf, T, "lift", side="left")


def _steep_leaf_and_press(phi_deg):
    """A blade whose hinge lies 20 cm under it (a petiole rising steeply to it): an arc about
    the hinge moves the ring mostly along the blade, and at 45° past the end of its outline
    at rest.  The ring laid in the blade 3 cm tipward of the centre, its handle across."""
    from dataclasses import replace

    from plans.primitives import Manipulation

    lf = replace(_blade(), hinge=np.array([-0.02, 0.0, -0.2]))
    T_c = np.eye(4)
    T_c[:3, :3] = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]
    T_c[0, 3] = 0.03
    T_in = T_c.copy()
    T_in[2, 3] = -0.03
    phi = np.radians(phi_deg)
    m = Manipulation("lift", 2 * lf.lever(0.03) * np.sin(phi / 2), phi, "arc")
    return lf, T_c, T_in, m.poses(lf, T_c, 0.03)


def test_a_leaf_carried_along_the_press_rests_on_the_tool_past_its_outline_at_rest():
    """The arc turns tool and blade together: the leaf rests where it did at the contact pose,
    turned by the arc's 45° more — though at rest its outline no longer reaches the ring (the
    search from rest alone found the tool clear of it: turn 0)."""
    lf, T_c, T_in, poses = _steep_leaf_and_press(45)
    at_contact = resting_turn(lf, T_c, "lift", T_start=T_in)
    assert resting_turn(lf, poses[-1], "lift", T_start=T_in) == 0.0
    rc = resting_contact(lf, poses[-1], "lift", T_start=T_in, path=[T_c, *poses[:-1]])
    assert rc.turn == pytest.approx(np.radians(45) + at_contact, abs=STEP) and rc.held


def test_a_leaf_springs_back_to_rest_when_the_tool_leaves_it():
    lf, T_c, T_in, poses = _steep_leaf_and_press(20)
    assert resting_turn(lf, poses[-1], "lift", T_start=T_in, path=[T_c, *poses[:-1]]) > 0.4
    assert resting_turn(lf, T_in, "lift", T_start=T_in, path=[T_c, *poses, T_c]) == 0.0


def test_a_turn_past_the_search_is_unknown_and_a_bad_kind_is_refused():
    assert resting_turn(_blade(), _tcp(z=-0.010), "push", max_turn=np.radians(5)) is None
    with pytest.raises(ValueError, match="lift"):
        resting_turn(_blade(), _tcp(), "pull")


def test_a_ring_resting_on_the_blade_holds_it_and_one_borne_by_the_tip_does_not():

    inside = resting_contact(_blade(), _tcp(), "push")  # the whole ring over the blade
    assert inside.held and inside.bearing > 0
    tip = resting_contact(_blade(), _tcp(x=0.096), "push")  # only its near arc over the tip
    assert tip.turn < 0 and not tip.held
    missed = resting_contact(_blade(), _tcp(z=0.010), "push")
    assert missed.turn == 0.0 and not missed.held
