"""A tiny hand-built twin, a registration of it at the inspection site, and a geometric
coverage stand-in, for the primitive / policy / loop tests (no renderer, no simulator)."""

from dataclasses import dataclass

import numpy as np

from drivers.interfaces import CameraIntrinsics
from plans.site import rot_z
from reconstruction.twin.model import (
    Component,
    LeafShape,
    Polyline,
    PotCylinder,
    SurfaceMesh,
    Twin,
)
from sim.station import aim

INTR = CameraIntrinsics(640, 360, 440.0, 440.0, 320.0, 180.0)


def square_leaf(centre, axis, size=0.06, n=8):
    """Points and a mesh of a flat square leaf in the plane z = centre z, ``axis`` in xy."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    b = np.array([-a[1], a[0], 0.0])
    u = np.linspace(-size / 2, size / 2, n)
    U, V = np.meshgrid(u, u)
    P = np.asarray(centre) + U.reshape(-1, 1) * a + V.reshape(-1, 1) * b
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            k = i * n + j
            F += [[k, k + 1, k + n], [k + 1, k + n + 1, k + n]]
    return P, np.array(F)


def tiny_twin(leaf_height=0.15, reach=0.07):
    """Pot, main stem, one petiole and one square leaf pointing along plant +x."""
    comps = [Component(1, "pot", np.array([0, 0, 0.05]), np.array([0, 0, 1.0]),
                       np.zeros((0, 3)), 0, cylinder=PotCylinder(0.06, 0.06, 0.10))]
    stem = np.array([[0, 0, 0.10], [0, 0, 0.30]])
    comps.append(Component(2, "main_stem", stem.mean(0), np.array([0, 0, 1.0]), stem, 2,
                           base=stem[0], polyline=Polyline(stem, np.array([0.004, 0.004]))))
    pet = np.array([[0, 0, leaf_height], [reach - 0.035, 0, leaf_height]])
    comps.append(Component(3, "side_stem", pet.mean(0), np.array([1.0, 0, 0]), pet, 2,
                           base=pet[0], polyline=Polyline(pet, np.array([0.002, 0.002])),
                           parent=2))
    c = np.array([reach, 0.0, leaf_height])
    P, F = square_leaf(c, [1, 0, 0])
    comps.append(Component(4, "leaf_top", c, np.array([1.0, 0, 0]), P, len(P),
                           shape=LeafShape(0.06, 0.06, 0.0036, leaf_height, "surface",
                                           length_obb=0.06),
                           normal=np.array([0, 0, 1.0]), base=c - [0.03, 0, 0],
                           mesh=SurfaceMesh(P, F), parent=3))
    return Twin(comps, np.zeros(0, int), np.eye(4), "pot", "m", "z")


@dataclass
class FakeRegistration:
    """What plans.inspection needs of a PlantRegistration, from known poses."""

    T_cam_turntable0: np.ndarray
    T_turntable_plant: np.ndarray

    def T_cam_plant(self, angle):
        return self.T_cam_turntable0 @ rot_z(angle) @ self.T_turntable_plant


def registration_at_site(station_cfg, site, yaw=0.4):
    m = station_cfg["inspection"]["camera"]["mount"]
    T_world_cam = aim(np.array(m["eye"], float), np.array(m["look_at"], float),
                      baseline_up=False, where="test")
    T_cam_tt0 = np.linalg.inv(T_world_cam) @ site.T_world_turntable(0.0)
    T_base_cam = np.linalg.inv(site.T_world_base) @ T_world_cam
    return FakeRegistration(T_cam_tt0, rot_z(yaw)), T_base_cam


@dataclass
class GeometricPrediction:
    coverage: float
    side: str
    rest_coverage: float = float("nan")  # the loop tells a slip by it (unknown: no slip test)


def facing_coverage(twin, leaf_id, motion, T_cam_plant, intrinsics, side, **kw):
    """Share of the leaf's points whose hidden side faces the camera after ``motion`` (no
    occlusion): a real, simple function of the motion, so the policy's ranking is testable."""
    leaf = twin.component(leaf_id)
    T = np.eye(4) if motion is None else motion.transform()
    P = leaf.points @ T[:3, :3].T + T[:3, 3]
    n = T[:3, :3] @ leaf.normal
    C = np.linalg.inv(T_cam_plant)[:3, 3]
    d = (C - P) @ n
    ok = d < 0 if side == "underside" else d > 0
    cos = np.abs(d) / np.linalg.norm(C - P, axis=1)
    return GeometricPrediction(float(np.mean(ok * cos)), side)


@dataclass
class Motion:
    hinge: np.ndarray
    axis: np.ndarray
    angle: float

    def transform(self):
        from plans.primitives import rotation

        T = np.eye(4)
        T[:3, :3] = R = rotation(self.axis, self.angle)
        T[:3, 3] = self.hinge - R @ self.hinge
        return T
