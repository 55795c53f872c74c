import numpy as np
import pytest

from plans.errors import PlantModelError
from plans.plant_obstacles import PotCylinder
from plans.twin_adapter import plant_obstacles_from_twin
from reconstruction.twin.model import Component, Polyline, SurfaceMesh, Twin
from reconstruction.twin.model import PotCylinder as TwinPot


def _twin(make_leaf, *, leaf_mesh=True, leaf_points=None, with_pot=True):
    pts = make_leaf([0.07, 0.0, 0.25]) if leaf_points is None else leaf_points
    from plans.plant_obstacles import leaf_surface_mesh

    mesh = SurfaceMesh(*leaf_surface_mesh(pts)) if leaf_mesh else None
    comps = [
        Component(2, "main_stem", np.zeros(3), np.array([0, 0, 1.0]), np.zeros((0, 3)), 0,
                  polyline=Polyline(np.array([[0, 0, 0.1], [0, 0, 0.2], [0, 0, 0.3]]),
                                    np.array([0.005, 0.004, 0.003]))),
        Component(3, "leaf_top", pts.mean(0), np.array([1.0, 0, 0]), pts, len(pts),
                  normal=np.array([0, 0, 1.0]), mesh=mesh),
    ]
    if with_pot:
        comps.insert(0, Component(1, "pot", np.zeros(3), np.array([0, 0, 1.0]),
                                  np.zeros((0, 3)), 0, cylinder=TwinPot(0.05, 0.06, 0.1)))
    return Twin(comps, np.zeros(0, int), np.eye(4), "pot" if with_pot else "stem_base", "m", "z")


def test_twin_becomes_obstacles_the_world_accepts(make_leaf, world, T_world_plant):
    plant = plant_obstacles_from_twin(_twin(make_leaf))
    assert [lf.leaf_id for lf in plant.leaves] == [3]
    assert plant.pot.radius == 0.06 and plant.pot.height == 0.1
    assert [s.name for s in plant.stems] == ["stem-2#0", "stem-2#1"]
    assert plant.stems[0].radius == 0.005
    world.set_plant(plant, T_world_plant)
    assert {"pot", "leaf-3", "stem-2#0", "stem-2#1"} <= {o.name for o in world.obstacles}


def test_leaf_without_mesh_is_meshed_from_its_points(make_leaf, world, T_world_plant):
    plant = plant_obstacles_from_twin(_twin(make_leaf, leaf_mesh=False))
    world.set_plant(plant, T_world_plant)
    assert len(world.obstacle("leaf-3").points) == 144


def test_twin_with_no_mesh_and_too_few_points_is_refused(make_leaf):
    with pytest.raises(PlantModelError, match="leaf-3: no surface mesh and 3 surface points"):
        plant_obstacles_from_twin(_twin(make_leaf, leaf_mesh=False,
                                        leaf_points=np.zeros((3, 3))))


def test_twin_without_pot_needs_one_given(make_leaf):
    twin = _twin(make_leaf, with_pot=False)
    with pytest.raises(PlantModelError, match="no pot cylinder"):
        plant_obstacles_from_twin(twin)
    assert plant_obstacles_from_twin(twin, pot=PotCylinder(0.05, 0.1)).pot.radius == 0.05
    with pytest.raises(PlantModelError, match="no components"):
        plant_obstacles_from_twin(Twin([], np.zeros(0, int), np.eye(4), "pot", "m", "z"))
