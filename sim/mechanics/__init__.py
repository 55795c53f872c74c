"""Quasi-static leaf mechanics: how the ring tool lifts, pushes, slips off and breaks leaves.

Why: the inspection sequences and the arm's contact check need a plant that answers the tool the
way the paper's failures read (a neighbour dragged into view, a leaf slipping off the ring, a
broken leaf) at the arm's 250 Hz tick, so this is a cheap kinematic model, not a dynamics engine.

Model
-----
* Every leaf (blade + petiole) is one rigid body hinged at ``LeafTruth.attachment`` about
  ``hinge_axis``; its state is a deflection δ (0 at rest, + lifts the tip) against a restoring
  torque ``stiffness·δ``.  The blade is kept as a height field θ_b(s, r) in hinge-centred
  cylindrical coordinates (s along the axis, r from it, θ about it from the blade's rest
  direction), so the rotated blade is θ_b + δ and "above/below the blade" is a sign of θ-θ_b-δ.
* Pushers are the tool's sample points (ring centre line with the tube radius, handle axis with
  the rod radius) and the blade sample points of every deflected leaf (``leaf_clearance``).  When
  a pusher point first comes within its radius + ``near_margin`` of a blade, inside the blade's
  (s, r) footprint, it takes the side it came from (its previous-step position); it then bounds δ
  from below (under the blade: lift) or above (push down) until it leaves the footprint or gets
  ``release_margin`` clear.  Each step every leaf takes the δ closest to rest within its bounds,
  so a leaf springs back at once, to the pusher or to rest; deflected leaves push their
  neighbours (Gauss-Seidel to a fixed point).  Conflicts: the kinematic tool wins over leaves,
  and between leaves the one nearer the tool in the push chain wins.
* Slip: while the tool holds a leaf (tool bound active, |δ| > ``hold_angle``) and the angle
  between the ring's plane and the blade at the binding contact exceeds ``slip_angle``, or that
  contact is within ``edge_margin`` of the tip or side edges, the leaf slips off: the tool is
  ignored by it until clear, and it springs back past the tool.
* Break: |δ| > ``break_angle`` breaks the leaf; it then hangs limp where it is pushed (no
  restoring torque: it keeps its angle, neither springing back nor drooping further).
* Force on the tool: stiffness·|δ| / lever (lever = the binding contact's distance from the hinge
  axis), against the contact's motion; neighbours pushed along are not added.

Limits: contact is with blades only (petioles and stems are ignored, stems do not bend), folds in
a blade are averaged into one height field, and distances are arcs about the hinge.
"""

from sim.mechanics.solver import LeafMechanics
from sim.mechanics.types import MechanicsEvent, MechanicsParams, MechanicsState

__all__ = ["LeafMechanics", "MechanicsEvent", "MechanicsParams", "MechanicsState"]
