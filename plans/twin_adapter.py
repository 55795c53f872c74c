"""The digital twin (reconstruction/twin) as planner obstacles.

Why a separate adapter: the twin describes the plant for people and measurements (classes,
shapes, scores); the planner needs only solids and surfaces.  Leaves → their fitted surface
mesh (or their points, meshed here), stems and petioles → capsule chains along the skeleton
polylines with their radii, the pot → its enclosing upright cylinder.  All in the plant
frame W, as the twin is.
"""

from __future__ import annotations

import numpy as np

from plans.errors import PlantModelError
from plans.plant_obstacles import LeafSurface, PlantObstacles, PotCylinder, StemTube

MIN_STEM_RADIUS = 0.002  # m: a skeleton radius below this is noise, not a thinner stem


def plant_obstacles_from_twin(twin, *, pot: PotCylinder | None = None) -> PlantObstacles:
    """``PlantObstacles`` from a :class:`reconstruction.twin.Twin`.

    ``pot`` replaces a missing pot (a twin framed at the stem base saw none); without either,
    a :class:`PlantModelError` says so — the planner will not guess the pot's size.
    """
    comps = list(getattr(twin, "components", None) or [])
    if not comps:
        raise PlantModelError("the twin has no components: nothing to build obstacles from")
    leaves, stems = [], []
    for c in twin.leaves():
        mesh = c.mesh
        if mesh is not None and len(mesh.faces):
            leaves.append(LeafSurface(int(c.id), points=np.asarray(c.points, float),
                                      vertices=np.asarray(mesh.vertices, float),
                                      faces=np.asarray(mesh.faces, np.int64)))
        else:
            leaves.append(LeafSurface(int(c.id), points=np.asarray(c.points, float)))
    for c in twin.stems():
        if c.polyline is None or len(c.polyline.points) < 2:
            raise PlantModelError(f"twin {c.cls} {c.id} has no centre line; cannot model it")
        P = np.asarray(c.polyline.points, float)
        r = np.maximum(np.asarray(c.polyline.radius, float), MIN_STEM_RADIUS)
        for k in range(len(P) - 1):
            stems.append(StemTube(f"stem-{c.id}#{k}", P[k:k + 2], float(max(r[k], r[k + 1]))))
    p = twin.pot()
    if p is not None and p.cylinder is not None:
        pot = PotCylinder(float(p.cylinder.radius), float(p.cylinder.height))
    elif pot is None:
        raise PlantModelError("the twin has no pot cylinder (framed at the stem base); give the "
                              "pot's radius and height")
    out = PlantObstacles(leaves, stems, pot, meta={"source": "twin",
                                                   "frame_source": twin.frame_source})
    out.validate()
    return out
