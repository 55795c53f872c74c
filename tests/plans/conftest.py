"""Shared fixtures: the arm at the inspection site, and a small synthetic plant near it."""

import numpy as np
import pytest
import yaml

from drivers.config_files import config_path
from drivers.interfaces import JointLimits
from drivers.yumi_joint_order import controller_deg_to_urdf_rad
from plans.collision_world import CollisionWorld
from plans.kinematics import IKSolver
from plans.plant_obstacles import LeafSurface, PlantObstacles, PotCylinder, StemTube
from plans.robot_model import RobotModel
from plans.site import load_inspection_site

HOME_DEG = (5.0, -60.0, -20.0, -25.0, -35.0, -5.0, -35.0)  # sim/robot_site.py's parked pose


@pytest.fixture(scope="session")
def station_cfg():
    return yaml.safe_load(config_path("station.sim.yaml").read_text())


@pytest.fixture(scope="session")
def site(station_cfg):
    return load_inspection_site(station_cfg)


@pytest.fixture(scope="session")
def robot(site):
    return RobotModel(T_world_base=site.T_world_base)


@pytest.fixture(scope="session")
def base_robot():
    return RobotModel()


@pytest.fixture()
def ik(robot):
    return IKSolver(robot, seed=3)


@pytest.fixture(scope="session")
def home():
    return controller_deg_to_urdf_rad(np.array(HOME_DEG))


@pytest.fixture(scope="session")
def work_q(robot):
    """The arm reaching over the inspection turntable: ring level, handle pointing away from
    the arm, TCP 20 cm above the plate, 5 cm beyond the axis."""
    from plans.approach import tool_pose

    T = tool_pose(np.array([1.95, 0.0, 0.20]), np.array([0.0, 0.0, 1.0]), 0.0,
                  np.array([-1.0, 0.0, 0.0]))
    return IKSolver(robot, seed=0).solve(T).q


@pytest.fixture(scope="session")
def limits(robot, site):
    return JointLimits(robot.lower, robot.upper, robot.velocity * site.speed_scale,
                       site.acceleration)


def leaf_points(centre, size=0.06, tilt=0.0, n=12):
    """A flat square leaf of points around ``centre`` (plant frame), tilted about x."""
    u = np.linspace(-size / 2, size / 2, n)
    U, V = np.meshgrid(u, u)
    P = np.stack([U.ravel(), V.ravel() * np.cos(tilt), V.ravel() * np.sin(tilt)], 1)
    return P + np.asarray(centre)


@pytest.fixture(scope="session")
def make_leaf():
    """Points of a flat square leaf: ``make_leaf(centre, size, tilt, n)``."""
    return leaf_points


@pytest.fixture()
def plant():
    """Pot, one stem, three leaves (plant frame)."""
    return PlantObstacles(
        leaves=[LeafSurface(1, points=leaf_points([0.07, 0.0, 0.25])),
                LeafSurface(2, points=leaf_points([0.0, 0.07, 0.30])),
                LeafSurface(3, points=leaf_points([-0.07, 0.0, 0.20]))],
        stems=[StemTube("stem", np.array([[0, 0, 0.1], [0, 0, 0.33]]), 0.005)],
        pot=PotCylinder(0.06, 0.10))


@pytest.fixture()
def T_world_plant(site):
    """The pot 20 cm off the turntable's axis, toward the camera (clear of ``work_q``)."""
    T = site.T_world_turntable(0.0)
    T[1, 3] -= 0.20
    return T


@pytest.fixture()
def world(robot, site):
    return CollisionWorld(robot, site.obstacles, clearance=site.clearance,
                          workspace=site.workspace)


@pytest.fixture()
def plant_world(world, plant, T_world_plant):
    world.set_plant(plant, T_world_plant)
    return world
