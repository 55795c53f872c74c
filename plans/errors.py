"""Typed planning failures: each says what was asked and why it cannot be done.

Why typed: the inspection sequence reacts differently to "no pose reaches that leaf" (pick
another approach or skip the leaf) than to "the arm starts in collision" (stop and ask the
operator), and a plan that is not there must never be mistaken for one that is.
"""

from __future__ import annotations


class PlanningError(RuntimeError):
    """Base of every planning failure."""


class ModelError(PlanningError):
    """The robot model or a configuration value cannot be used (bad URDF, frame, limits)."""


class UnreachableError(PlanningError):
    """No joint configuration within the limits puts the tool at the requested pose."""


class StartInCollisionError(PlanningError):
    """The start configuration already collides (or breaks a limit); nothing was planned."""


class GoalInCollisionError(PlanningError):
    """Every configuration found for the goal collides with something it may not touch."""


class NoPathError(PlanningError):
    """The planner found no collision-free path within its time budget."""


class CartesianPathError(PlanningError):
    """A straight tool segment cannot be followed (IK jump, limit, or collision on the line)."""


class PlantModelError(PlanningError):
    """The plant model (the twin) cannot be turned into obstacles: no mesh, no points, bad data."""


class TimingError(PlanningError):
    """The path cannot be time-parametrised within the velocity and acceleration limits."""


class PlanVerificationError(PlanningError):
    """A stored plan fails re-verification (limits, collisions, or a changed world)."""
