"""Collision geometry the URDF declares: the robot's own fact, read the same way by the planner
(`plans/`) and the simulated arm (`sim/`), so the two can never disagree about a link's size."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class LinkCapsule:
    """A URDF collision cylinder read as a capsule: axis ends ``a``, ``b`` in the link frame."""

    link: str
    name: str
    a: np.ndarray
    b: np.ndarray
    radius: float


def read_link_capsules(urdf: Path) -> list[LinkCapsule]:
    """Every ``<collision><cylinder>`` of the URDF as a capsule along the cylinder's axis."""
    out = []
    for link in ET.parse(urdf).getroot().iter("link"):
        for k, col in enumerate(link.iter("collision")):
            cyl = col.find("geometry/cylinder")
            if cyl is None:
                continue
            org = col.find("origin")
            org = {} if org is None else org.attrib
            xyz = np.array([float(v) for v in org.get("xyz", "0 0 0").split()])
            rpy = [float(v) for v in org.get("rpy", "0 0 0").split()]
            R = Rotation.from_euler("xyz", rpy).as_matrix()  # URDF rpy: fixed axes x, y, z
            half = R @ np.array([0.0, 0.0, float(cyl.get("length")) / 2])
            out.append(LinkCapsule(link.get("name"), col.get("name", f"collision_{k}"),
                                   xyz - half, xyz + half, float(cyl.get("radius"))))
    return out
