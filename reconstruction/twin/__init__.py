"""Segmentation, leaf detection, measurement and the digital twin (issue 5).

Entry points: :func:`analyze` (cloud file → twin directory) and :func:`load_twin`.
"""

from reconstruction.twin.analyze import analyze
from reconstruction.twin.model import Component, LeafShape, Polyline, PotCylinder, SurfaceMesh, Twin
from reconstruction.twin.store import load_twin, write_twin

__all__ = ["analyze", "load_twin", "write_twin", "Twin", "Component", "LeafShape", "Polyline",
           "PotCylinder", "SurfaceMesh"]
