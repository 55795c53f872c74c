"""The simulated station world: the plant, where it stands, the turntables' true angles, the
lightbox, and what the arm's tool does to the leaves.

This is the one place that holds ground truth.  Devices in ``sim/twins.py`` read and change
it; the controller only ever sees those devices through ``drivers/`` interfaces.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim import ids
from sim.clock import SimClock
from sim.plants.model import Plant
from sim.render.camera import PinholeCamera
from sim.render.markers import marker_scene_part
from sim.render.props import lightbox_parts, place_parts, turntable_parts
from sim.render.scene import RayScene, RenderResult, SensorNoise


class SimConfigError(ValueError):
    """A simulated station description that cannot be built; names the field and the problem."""


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def translation(xyz) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


@dataclass
class Site:
    """A turntable and what stands around it (the lightbox at the scan site)."""

    name: str
    position: np.ndarray  # turntable top centre in the world
    angle: float = 0.0  # the plate's TRUE angle (radians); encoders report their own idea
    props_world: list = field(default_factory=list)  # static parts, world frame
    plate_parts: list = field(default_factory=list)  # parts riding on the plate, plate frame

    def T_world_turntable(self) -> np.ndarray:
        return translation(self.position) @ rot_z(self.angle)


class SimWorld:
    """Plant + sites + mechanics; renders what a camera at a pose would see."""

    def __init__(
        self,
        plant: Plant,
        sites: dict[str, Site],
        *,
        plant_site: str = "scan",
        T_turntable_plant: np.ndarray | None = None,
        noise: SensorNoise | None = None,
        clock: SimClock | None = None,
    ):
        if plant_site not in sites:
            raise SimConfigError(f"plant site {plant_site!r} is not one of {sorted(sites)}")
        self.plant = plant
        self.sites = sites
        self.plant_site = plant_site
        self.T_turntable_plant = np.eye(4) if T_turntable_plant is None else T_turntable_plant
        self.noise = noise if noise is not None else SensorNoise()
        self.clock = clock or SimClock()
        self.mechanics = None  # created by attach_mechanics() when an arm is present
        self.last_truth: dict[str, RenderResult] = {}  # camera name → its last render (evaluation)
        self._scene_cache: dict[str, tuple[tuple, RayScene]] = {}
        self._scene_sources: dict[str, list] = {}  # site → things that move (the arm's tool)

    # ---- poses ------------------------------------------------------------------------
    def T_world_turntable(self, site: str) -> np.ndarray:
        return self.sites[site].T_world_turntable()

    def T_world_plant(self) -> np.ndarray:
        return self.T_world_turntable(self.plant_site) @ self.T_turntable_plant

    def set_turntable_angle(self, site: str, angle: float) -> None:
        self.sites[site].angle = float(np.mod(angle, 2 * np.pi))

    def move_plant(self, site: str, T_turntable_plant: np.ndarray | None = None) -> None:
        """Carry the pot to another site's turntable (an operator's job)."""
        if site not in self.sites:
            raise SimConfigError(f"no site {site!r}; sites are {sorted(self.sites)}")
        self.plant_site = site
        if T_turntable_plant is not None:
            self.T_turntable_plant = T_turntable_plant
        self._scene_cache.clear()

    # ---- geometry ---------------------------------------------------------------------
    def plant_components(self):
        """The plant's components as they are now (leaves moved by the tool, if any)."""
        if self.mechanics is not None:
            return self.mechanics.deformed_components()
        return self.plant.components

    def _mechanics_key(self) -> tuple:
        if self.mechanics is None:
            return ()
        return tuple(
            round(float(self.mechanics.deflection(lf.leaf_id)), 6) for lf in self.plant.leaves
        )

    def add_scene_source(self, site: str, source) -> None:
        """Draw ``source`` in ``site``'s scenes: it has ``parts()`` (render parts, world frame,
        as they are now) and ``key()`` (changes whenever those parts move, so a cached scene
        is rebuilt) — the arm and its tool, which the cameras see wherever the arm holds them."""
        if site not in self.sites:
            raise SimConfigError(f"no site {site!r}; sites are {sorted(self.sites)}")
        self._scene_sources.setdefault(site, []).append(source)
        self._scene_cache.pop(site, None)

    def scene_sources(self, site: str) -> list:
        """The moving things drawn in ``site``'s scenes (a copy)."""
        return list(self._scene_sources.get(site, ()))

    def remove_scene_source(self, site: str, source) -> None:
        """Stop drawing ``source`` (added with :meth:`add_scene_source`) in ``site``'s scenes."""
        try:
            self._scene_sources.get(site, []).remove(source)
        except ValueError:
            raise SimConfigError(f"{source!r} is not drawn in site {site!r}") from None
        self._scene_cache.pop(site, None)

    def scene_parts(self, site: str) -> list:
        s = self.sites[site]
        T_wt = s.T_world_turntable()
        parts = list(s.props_world) + place_parts(s.plate_parts, T_wt)
        if site == self.plant_site:
            T_wp = T_wt @ self.T_turntable_plant
            parts += [(c.mesh.transformed(T_wp), c.id, c.material) for c in self.plant_components()]
            if self.plant.marker is not None:
                parts.append(marker_scene_part(self.plant.marker, T_wp, ids.POT_MARKER))
        for src in self._scene_sources.get(site, ()):
            parts += src.parts()
        return parts

    def scene(self, site: str) -> RayScene:
        key = (
            self.sites[site].angle,
            self.plant_site,
            self._mechanics_key(),
            tuple(self.T_turntable_plant.ravel()),
            tuple(src.key() for src in self._scene_sources.get(site, ())),
        )
        cached = self._scene_cache.get(site)
        if cached is None or cached[0] != key:
            cached = (key, RayScene(self.scene_parts(site)))
            self._scene_cache[site] = cached
        return cached[1]

    def render(
        self,
        site: str,
        camera_name: str,
        camera: PinholeCamera,
        exposure: float,
        rng: np.random.Generator,
    ) -> RenderResult:
        result = self.scene(site).render(camera, exposure=exposure, noise=self.noise, rng=rng)
        self.last_truth[camera_name] = result
        return result

    def check_camera_view(self, name: str, camera: PinholeCamera, site: str) -> None:
        """Refuse a camera that cannot see its turntable (behind it, or outside the image)."""
        target = self.sites[site].position + np.array([0.0, 0.0, 0.15])
        T_cam_world = np.linalg.inv(camera.T_world_cam)
        p = T_cam_world[:3, :3] @ target + T_cam_world[:3, 3]
        if p[2] <= 0.05:
            raise SimConfigError(
                f"camera {name!r} looks away from the {site} turntable: its centre is "
                f"{'behind' if p[2] <= 0 else 'at'} the camera (z = {p[2]:.3f} m)"
            )
        uv = camera.project(target[None])[0]
        w, h = camera.intrinsics.width, camera.intrinsics.height
        if not (0 <= uv[0] < w and 0 <= uv[1] < h):
            raise SimConfigError(
                f"camera {name!r}: the {site} turntable centre projects to pixel "
                f"({uv[0]:.0f}, {uv[1]:.0f}), outside its {w}×{h} image"
            )


def scan_site(position, *, turntable_radius: float = 0.22) -> Site:
    """The lightbox site: white open-fronted box around a marker-ringed turntable."""
    pos = np.asarray(position, dtype=np.float64)
    return Site(
        "scan",
        pos,
        props_world=place_parts(lightbox_parts(), translation(pos)),
        plate_parts=turntable_parts(radius=turntable_radius),
    )


def inspection_site(position, *, turntable_radius: float = 0.22) -> Site:
    """The robot's site: a turntable on an open bench (no lightbox)."""
    pos = np.asarray(position, dtype=np.float64)
    return Site("inspection", pos, plate_parts=turntable_parts(radius=turntable_radius))
