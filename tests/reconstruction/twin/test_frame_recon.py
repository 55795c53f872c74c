"""The plant frame from a reconstruction-like cloud: turntable and floaters under the pot, a
thin lower wall, a rim standing out of the fitted wall."""

import numpy as np
import pytest

from reconstruction.twin.frame import fit_frame
from reconstruction.twin.potsoil import pot_soil_masks


def _pot_cloud(wall_from=0.0, rim_out=0.004, seed=0):
    """A 12 cm pot (r 5.5 → 7.5 cm) from z = ``wall_from`` up, its rim ``rim_out`` outside the
    wall, and a turntable disc of floaters 1.5 cm under its bottom."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(wall_from, 0.12, 20000)
    th = rng.uniform(0, 2 * np.pi, len(z))
    r = 0.055 + (0.075 - 0.055) * z / 0.12
    wall = np.stack([r * np.cos(th), r * np.sin(th), z], 1)
    th = rng.uniform(0, 2 * np.pi, 3000)
    zr = rng.uniform(0.11, 0.12, len(th))
    rim = np.stack([(0.075 + rim_out) * np.cos(th), (0.075 + rim_out) * np.sin(th), zr], 1)
    rr, tt = 0.15 * np.sqrt(rng.random(4000)), rng.uniform(0, 2 * np.pi, 4000)
    disc = np.stack([rr * np.cos(tt), rr * np.sin(tt), rng.normal(-0.015, 0.002, 4000)], 1)
    pts = np.concatenate([wall, rim, disc])
    return pts + rng.normal(0, 0.0005, pts.shape), len(wall), len(rim)


@pytest.mark.parametrize("wall_from", [0.0, 0.03])
def test_floaters_under_the_pot_do_not_move_its_bottom(wall_from):
    pts, _, _ = _pot_cloud(wall_from)
    f = fit_frame(pts)
    assert f.source == "pot"
    assert np.allclose(f.origin[:2], 0.0, atol=0.002)
    assert abs(f.origin[2] - wall_from) < 0.003  # the lowest wall seen, not the floaters


def test_a_rim_outside_the_fitted_wall_is_pot():
    pts, n_wall, n_rim = _pot_cloud(rim_out=0.009)
    f = fit_frame(pts)
    pot, _, _ = pot_soil_masks(pts - f.origin, f)
    assert pot[:n_wall].mean() > 0.95 and pot[n_wall:n_wall + n_rim].mean() > 0.95
