"""Quasi-static leaf mechanics: how the ring tool lifts, pushes, slips off and breaks leaves.

Why: the inspection sequences and the arm's contact check need a plant that answers the tool the
way the paper's failures read (a neighbour dragged into view, a leaf slipping off the ring, a
broken leaf) at the arm's 250 Hz tick, so this is a cheap kinematic model, not a dynamics engine.

Model
-----
* Every leaf (blade + petiole) is one rigid body hinged at ``LeafTruth.attachment`` about
  ``hinge_axis``; its state is a deflection δ (0 at rest, + lifts the tip) against a restoring
  torque ``stiffness·δ``.  The blade is a height field over its own rest frame (u base→tip, v
  across, w its mean top normal), one tangent plane per grid cell.  A point is compared with the
  blade by turning it back by -δ into that frame; relative to the blade it circles the hinge
  axis, so the δ at which it would touch a cell's plane has a closed form.
* Pushers are the tool's sample points (ring centre line with the tube radius, handle axis with
  the rod radius) and the blade sample points of every deflected leaf (``leaf_clearance``).  When
  a pusher point first comes within its radius + ``near_margin`` of a blade, inside the blade's
  (u, v) footprint, it takes the side it came from (its previous-step position); it then bounds δ
  from below or above (a lift from under the blade raises it, a push from above lowers it) until
  it leaves the footprint or gets ``release_margin`` clear.  A point whose motion relative to
  the blade is nearly tangential (``min_push_cos``) slides along it and sets no bound.
* Quasi-static: each step every leaf takes the δ closest to rest within its bounds, so it springs
  back at once, to the pusher or to rest.  Deflected leaves push their neighbours, down the chain
  from the tool only (a leaf feels leaves nearer the tool than itself, so none can hold another
  up); Gauss-Seidel to a fixed point, at most ``max_iterations`` per step.  The kinematic tool
  wins every conflict.
* Slip: while the tool holds a leaf (tool bound active, |δ| > ``hold_angle``), if the angle
  between the ring's plane and the blade at the binding contact exceeds ``slip_angle``, or the
  tool holds it only by its tip or one side edge (within ``edge_margin``), the leaf slips off: the
  tool is ignored by it until clear of it, and it springs back past the tool.
* Break: |δ| > ``break_angle`` breaks the leaf; it then hangs limp where it is pushed (no
  restoring torque: it keeps its angle, neither springing back nor drooping further), and is a
  fixed support for the leaves on it.
* Force on the tool: stiffness·|δ| / lever (lever = the binding contact's distance from the hinge
  axis), against the contact's motion; neighbours pushed along are not added.

Limits: contact is with blades only (petioles and stems are ignored, stems do not bend); a blade
that folds over itself along its mean normal is averaged into one height field; contacts are
sampled (64 ring points, handle points 4 mm apart, 64 points per pushing blade).
"""

from sim.mechanics.solver import LeafMechanics
from sim.mechanics.types import MechanicsEvent, MechanicsParams, MechanicsState

__all__ = ["LeafMechanics", "MechanicsEvent", "MechanicsParams", "MechanicsState"]
