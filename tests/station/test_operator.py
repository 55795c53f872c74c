"""The simulated operator: the pot carried between the plates (the same spot every time, so a
restarted station finds it where registration saw it), the hand-eye board clamped and removed."""

import numpy as np
import pytest

from drivers.interfaces import SafetyViolation
from sim.arm_marker import BOARD_ID
from station.station_file import open_station


def devices(seed=0):
    return open_station(None, plant="pepper-1", seed=seed)


def test_the_pot_lands_at_the_same_seeded_spot_in_every_process():
    placements = []
    for _ in range(2):
        with devices() as d:
            assert d.operator.place_plant("inspection") is True
            assert d.operator.place_plant("inspection") is False  # stays untouched
            placements.append(d.operator.world.T_turntable_plant.copy())
            assert d.operator.world.plant_site == "inspection"
    assert np.array_equal(placements[0], placements[1])
    with devices(seed=1) as d:
        d.operator.place_plant("inspection")
        other = d.operator.world.T_turntable_plant
    assert not np.allclose(other, placements[0])
    off = np.linalg.norm(placements[0][:2, 3])
    assert off <= 0.01  # a person puts it near the centre


def test_the_pot_goes_back_to_its_first_spot_on_the_scan_plate():
    with devices() as d:
        world = d.operator.world
        first = world.T_turntable_plant.copy()
        d.operator.place_plant("inspection")
        assert d.operator.place_plant("scan") is True
        assert world.plant_site == "scan" and np.array_equal(world.T_turntable_plant, first)


def test_the_board_is_drawn_only_while_clamped():
    with devices() as d:
        world = d.operator.world

        def board_drawn():
            return any(part[1] == BOARD_ID for part in world.scene_parts("inspection"))

        assert not board_drawn()
        d.operator.mount_board()
        assert board_drawn()
        d.operator.remove_board()
        assert not board_drawn()


def test_the_operator_waits_for_the_interlocks():
    with devices() as d:
        d.operator.add_interlock(lambda: "yumi-right is not parked")
        with pytest.raises(SafetyViolation, match="not parked"):
            d.operator.place_plant("inspection")
        assert d.operator.world.plant_site == "scan"
