"""The mechanics' knobs and what a step reports, apart from the solve that produces them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MechanicsParams:
    """Tool geometry (defaults: the paper's ring tool) and the contact model's tolerances."""

    ring_radius: float = 0.025  # inner (hole) radius of the ring, m
    tube_radius: float = 0.004
    handle_radius: float = 0.006
    handle_length: float = 0.12  # from the ring's outer edge along TCP −x to the flange
    ring_samples: int = 64
    handle_spacing: float = 0.004
    slip_angle: float = math.radians(35.0)  # ring plane vs blade at the contact
    hold_angle: float = math.radians(0.5)  # |δ| from which the tool counts as holding a leaf
    edge_margin: float = 0.003  # a held contact this close to the tip/side edges slips off
    support_tol: float = 0.001  # tool points this close to the blade share in holding it
    near_margin: float = 0.006  # > the largest tool step (2 mm) plus slack
    release_margin: float = 0.012
    contact_tol: float = 0.0005
    leaf_clearance: float = 0.0005
    min_push_cos: float = 0.1  # a pusher moving more tangentially than this slides along
    leaf_samples: int = 64  # blade points a deflected leaf pushes its neighbours with
    grid_cells: int = 40  # height-field cells along the blade's longer extent
    max_iterations: int = 12
    tol: float = 1e-5  # rad, fixed-point convergence (1 µm at a 10 cm lever)


@dataclass(frozen=True)
class MechanicsEvent:
    """Something the arm or the evaluation should hear about: a contact change, slip or break."""

    kind: str  # "contact_start", "contact_end", "slip", "break"
    leaf_id: int
    t: float
    angle: float  # the leaf's deflection then, rad
    reason: str = ""  # slips: "angle" or "edge"


@dataclass
class MechanicsState:
    """What one :meth:`LeafMechanics.step` leaves the leaves in, and what happened during it."""

    t: float
    deflections: dict[int, float]  # rad per leaf id
    contacts: list[int]  # leaves the tool touches
    forces: dict[int, float]  # N, per leaf the tool holds
    tool_force: np.ndarray  # (3,) N, the held leaves' push on the tool, plant frame
    events: list[MechanicsEvent]  # since the previous step
    broken: list[int]

    @property
    def contact_names(self) -> list[str]:
        return [f"leaf-{i}" for i in self.contacts]
