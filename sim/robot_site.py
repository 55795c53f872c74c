"""The arm at the inspection site: the YuMi twin, its ring tool, and what they can touch.

:class:`PlantContactEnvironment` is the arm's view of the physical world each control tick:
the tool's ring drives the leaf mechanics (a lifted leaf moves, and is reported as touched),
and every link is checked against the plant, pot, turntable and bench.
"""

from __future__ import annotations

import numpy as np

from drivers.interfaces import Contact
from drivers.yumi_joint_order import controller_deg_to_urdf_rad
from sim import ids
from sim.arm import SimArm, SimRingTool, load_ring_tool_config
from sim.contacts import BoxObstacle, CylinderObstacle, PointCloudObstacle, capsule_contacts
from sim.mechanics import LeafMechanics, MechanicsParams
from sim.plants.model import ComponentKind, Material, Mesh
from sim.plants.tubes import tube
from sim.world import SimConfigError, SimWorld, rot_z, translation

# Parked pose of the right arm, RAPID order [rax_1..rax_6, eax_a], degrees: raised, every link
# ≥ 0.32 m from the inspection turntable axis (found by a seeded search over the joint limits).
HOME_CONTROLLER_DEG = (5.0, -60.0, -20.0, -25.0, -35.0, -5.0, -35.0)
# Arm links drawn into the inspection camera's images besides the tool: none for now.  The
# URDF's wrist shell (link_7_r, a 35 mm-radius collision cylinder, larger than the real wrist)
# hid a corner marker of the hand-eye board clamped beside the handle, and the controller's
# coverage prediction models the tool only.
VISIBLE_ARM_LINKS: tuple[str, ...] = ()
TOOL_MATERIAL = Material(kind="plain", color=(0.10, 0.10, 0.11), noise=0.03, specular=0.25,
                         pattern_seed=ids.TOOL)  # dark anodised aluminium
ARM_MATERIAL = Material(kind="plain", color=(0.55, 0.56, 0.58), noise=0.03, specular=0.15,
                        pattern_seed=ids.ARM_LINK_BASE)  # the YuMi's light grey shell
BENCH_Z = -0.03  # the turntable stands on a bench whose top is 3 cm below the plate
TURNTABLE_THICKNESS = 0.03


class PlantContactEnvironment:
    """Contacts of the arm with the plant (through the leaf mechanics) and the site's props."""

    def __init__(self, world: SimWorld, arm: SimArm, site: str, tool_links: tuple[str, ...],
                 turntable_radius: float = 0.22):
        self.world, self.arm, self.site = world, arm, site
        self.tool_links = set(tool_links)
        self.turntable_radius = turntable_radius
        self._leaf_clouds: dict[int, tuple[float, PointCloudObstacle]] = {}
        self._fixed_plant = self._plant_fixed_obstacles()

    def _plant_fixed_obstacles(self) -> list:
        plant = self.world.plant
        obs = [CylinderObstacle("pot", (0.0, 0.0), plant.pot.radius_top, 0.0, plant.pot.height)]
        stems = [c.mesh.vertices for c in plant.components
                 if c.kind in (ComponentKind.MAIN_STEM, ComponentKind.SIDE_STEM)]
        if stems:
            obs.append(PointCloudObstacle("stem", np.concatenate(stems), radius=0.002))
        return obs

    def _leaf_obstacles(self) -> list:
        """Each leaf (blade + petiole) where the mechanics has put it, re-built only if it moved."""
        mech, plant = self.world.mechanics, self.world.plant
        out = []
        for lf in plant.leaves:
            d = mech.deflection(lf.leaf_id)
            cached = self._leaf_clouds.get(lf.leaf_id)
            if cached is None or cached[0] != d:
                T = mech.leaf_transform(lf.leaf_id)
                verts = [plant.component(lf.leaf_id).mesh.vertices]
                if lf.petiole_id is not None:
                    verts.append(plant.component(lf.petiole_id).mesh.vertices)
                pts = np.concatenate(verts) @ T[:3, :3].T + T[:3, 3]
                cached = (d, PointCloudObstacle(f"leaf-{lf.leaf_id}", pts, radius=0.001))
                self._leaf_clouds[lf.leaf_id] = cached
            out.append(cached[1])
        return out

    def _site_obstacles_world(self) -> list:
        c = self.world.sites[self.site].position
        r = self.turntable_radius
        return [CylinderObstacle("turntable", (c[0], c[1]), r, c[2] - TURNTABLE_THICKNESS, c[2]),
                BoxObstacle("bench", c + [-1.0, -1.0, BENCH_Z - 0.05], c + [1.0, 1.0, BENCH_Z])]

    def on_arm_motion(self, t, q, T_world_links, T_world_tcp) -> list[Contact]:
        capsules = self.arm.capsules_from_poses(T_world_links)
        contacts = capsule_contacts(capsules, self._site_obstacles_world())
        if self.world.plant_site != self.site:
            return contacts
        T_plant_world = np.linalg.inv(self.world.T_world_plant())
        state = self.world.mechanics.step(T_plant_world @ T_world_tcp, t)
        contacts += [Contact(link=next(iter(self.tool_links)), obj=name, depth=0.0)
                     for name in state.contact_names]
        R, p = T_plant_world[:3, :3], T_plant_world[:3, 3]
        in_plant = [(name, R @ a + p, R @ b + p, rad) for name, a, b, rad in capsules]
        arm_only = [c for c in in_plant if c[0] not in self.tool_links]
        tool_only = [c for c in in_plant if c[0] in self.tool_links]
        # The tool's own touches of leaves come from the mechanics; the rest of the arm's
        # touch anything.  Everything touches the pot and the stems.
        contacts += capsule_contacts(arm_only, self._fixed_plant + self._leaf_obstacles())
        contacts += capsule_contacts(tool_only, self._fixed_plant)
        return contacts


def capsule_mesh(a, b, radius: float, sides: int = 16) -> Mesh:
    """A closed capsule (cylinder a–b with rounded ends) as a render mesh; the ring's straight
    pieces overlap at their rounded ends, so the drawn ring has no gaps."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = b - a
    L = float(np.linalg.norm(d))
    u = d / L if L > 1e-12 else np.array([0.0, 0.0, 1.0])
    th = np.deg2rad([15.0, 45.0, 75.0])  # cap rings from the pole towards the equator
    off, rad = radius * np.cos(th), radius * np.sin(th)
    centre = np.concatenate([a - off[:, None] * u, [a, b], b + off[::-1, None] * u])
    radii = np.concatenate([rad, [radius, radius], rad[::-1]])
    return tube(centre, radii, sides)


class ArmView:
    """The ring tool (and any ``arm_links``) as the cameras see them: the arm's URDF collision
    capsules at its joints now, drawn as dark / grey render parts (ids.TOOL /
    ids.ARM_LINK_BASE + k), so the images and the true coverage both see the held tool."""

    def __init__(self, arm: SimArm, tool_links, arm_links=VISIBLE_ARM_LINKS):
        self.arm = arm
        self.tool_links = tuple(tool_links)
        self.arm_links = tuple(arm_links)
        missing = [n for n in self.tool_links + self.arm_links if n not in arm.link_names]
        if missing:
            raise SimConfigError(f"arm {arm.name!r} has no link(s) {missing} to draw")

    def key(self) -> tuple:
        return tuple(np.round(self.arm.current_q(), 9))

    def parts(self) -> list:
        out = []
        for link, a, b, r in self.arm.link_capsules(self.arm.current_q(), include_static=True):
            if link in self.tool_links:
                out.append((capsule_mesh(a, b, r), ids.TOOL, TOOL_MATERIAL))
            elif link in self.arm_links:
                k = self.arm_links.index(link)
                out.append((capsule_mesh(a, b, r), ids.ARM_LINK_BASE + k, ARM_MATERIAL))
        return out


class HeldTool:
    """The ring tool alone, drawn at a TCP pose one sets (no arm, no mechanics): evaluation
    only — what the held ring and handle would hide wherever a plan could put them.  Its
    shape is the arm's tool capsules, taken relative to the TCP once."""

    def __init__(self, arm: SimArm, tool_links):
        T_tcp_world = np.linalg.inv(arm.tcp_pose())
        R, t = T_tcp_world[:3, :3], T_tcp_world[:3, 3]
        self._caps = [(R @ a + t, R @ b + t, r)
                      for link, a, b, r in arm.link_capsules(include_static=True)
                      if link in tuple(tool_links)]
        if not self._caps:
            raise SimConfigError(f"arm {arm.name!r} has none of the tool links {tool_links}")
        self.T_world_tcp: np.ndarray | None = None  # None: not drawn

    def capsules(self) -> list:
        """(a, b, radius) per tool capsule, TCP frame."""
        return list(self._caps)

    def key(self) -> tuple:
        return () if self.T_world_tcp is None else tuple(np.round(self.T_world_tcp, 9).ravel())

    def parts(self) -> list:
        if self.T_world_tcp is None:
            return []
        R, t = self.T_world_tcp[:3, :3], self.T_world_tcp[:3, 3]
        return [(capsule_mesh(R @ a + t, R @ b + t, r), ids.TOOL, TOOL_MATERIAL)
                for a, b, r in self._caps]


def attach_arm(station, insp_cfg: dict) -> None:
    """Give ``station`` its YuMi right arm and ring tool from the station file's inspection part."""
    world: SimWorld = station.world
    arm_cfg, tool_cfg = insp_cfg["arm"], insp_cfg["tool"]
    try:
        base = np.asarray(arm_cfg.get("base_position", [0.0, 0.0, 0.0]), dtype=np.float64)
        yaw = np.deg2rad(float(arm_cfg.get("base_yaw_deg", 0.0)))
    except (TypeError, ValueError) as e:
        raise SimConfigError(f"inspection.arm: bad base pose: {e}") from None
    urdf = arm_cfg.get("urdf", "robots/yumi_right.urdf")
    from drivers.config_files import config_path

    tool_geometry = load_ring_tool_config(config_path(tool_cfg.get("geometry",
                                                                   "robots/ring_tool.yaml")))
    arm = SimArm(
        str(arm_cfg["name"]), urdf=config_path(urdf), T_world_base=translation(base) @ rot_z(yaw),
        q0=controller_deg_to_urdf_rad(np.asarray(HOME_CONTROLLER_DEG)),
        speed_scale=float(arm_cfg.get("speed_scale", 1.0)),
        acceleration=arm_cfg.get("max_accel"), clock=world.clock, faults=station.faults)
    tool = SimRingTool(str(tool_cfg["name"]), arm=arm,
                       config=config_path(tool_cfg.get("geometry", "robots/ring_tool.yaml")))
    ring = tool_geometry["ring"]
    world.mechanics = LeafMechanics(world.plant, MechanicsParams(
        ring_radius=float(ring["inner_radius"]), tube_radius=float(ring["tube_radius"]),
        handle_radius=float(tool_geometry["handle"]["radius"]),
        handle_length=float(tool_geometry["handle"]["length"])))
    arm.env = PlantContactEnvironment(world, arm, "inspection", tool.links)
    world.add_scene_source("inspection", ArmView(arm, tool.links))
    station.arm, station.tool = arm, tool
    board = insp_cfg.get("calibration_board")
    if board:  # {geometry: robots/calibration_board.yaml}: clamped on the flange for hand-eye
        from plans.hand_eye_board import load_calibration_board
        from sim.arm_marker import mount_calibration_board

        geometry = board.get("geometry", "robots/calibration_board.yaml") if isinstance(
            board, dict) else "robots/calibration_board.yaml"
        mount_calibration_board(station, load_calibration_board(config_path(geometry)))
