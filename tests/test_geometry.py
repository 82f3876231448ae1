"""Occupancy rasterisation and bilinear lookups against direct geometric checks."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.geometry import Grid, occupancy_grid
from testbed.scene import Bounds, Circle, Rectangle, Scene


def scene():
    return Scene("g", Bounds(0, 0, 10, 6), obstacles=(Circle((3, 3), 1.0), Rectangle((7, 3), (2, 1))))


def test_occupancy_matches_point_tests():
    grid, occ = occupancy_grid(scene(), resolution=0.1)
    assert occ.shape == (60, 100)
    c = grid.cell_centers()
    in_circle = np.linalg.norm(c - [3, 3], axis=-1) < 1.0
    in_rect = (np.abs(c[..., 0] - 7) < 1) & (np.abs(c[..., 1] - 3) < 0.5)
    np.testing.assert_array_equal(occ, in_circle | in_rect)


def test_inflation_grows_obstacles_and_walls():
    grid, occ = occupancy_grid(scene(), resolution=0.1, inflate=0.3)
    c = grid.cell_centers()
    d_circle = np.linalg.norm(c - [3, 3], axis=-1)
    assert occ[d_circle < 1.25].all() and not occ[(d_circle > 1.35) & (d_circle < 1.5)].any()
    assert occ[:, 0].all() and occ[0, :].all() and not occ[30, 50]


def test_bilinear_sample_is_exact_for_linear_fields():
    grid = Grid((0.0, 0.0), 0.5, (8, 10))
    c = grid.cell_centers()
    field = 2 * c[..., 0] - 3 * c[..., 1] + 1
    pts = np.random.default_rng(0).uniform([0.25, 0.25], [4.75, 3.75], size=(50, 2))
    np.testing.assert_allclose(grid.sample(field, pts), 2 * pts[:, 0] - 3 * pts[:, 1] + 1, atol=1e-9)
    vec = np.stack([field, -field], -1)
    assert grid.sample(vec, pts).shape == (50, 2)


def test_a_raster_is_built_once_per_scene_and_resolution_and_is_read_only():
    from testbed.geometry import conservative_occupancy

    s = scene()
    a, b = occupancy_grid(s, 0.25, 0.1), occupancy_grid(scene(), 0.25, 0.1)  # equal scenes share it
    assert a[1] is b[1] and occupancy_grid(s, 0.25, 0.2)[1] is not a[1]
    assert conservative_occupancy(s, 0.25)[1] is not occupancy_grid(s, 0.25)[1]
    with pytest.raises(ValueError):
        a[1][0, 0] = True


def test_signed_clearance_matches_brute_force():
    from testbed.geometry import signed_clearance

    rng = np.random.default_rng(3)
    occupied = rng.random((9, 11)) < 0.3
    res = 0.2
    got = signed_clearance(occupied, res)
    iy, ix = np.indices(occupied.shape)
    cells = np.stack([iy.ravel(), ix.ravel()], 1)
    for (y, x), value in zip(cells, got.ravel()):
        other = cells[occupied.ravel() != occupied[y, x]]  # nearest cell of the other kind
        d = np.sqrt(((other - [y, x]) ** 2).sum(1)).min() * res
        expected = -d + 0.5 * res if occupied[y, x] else d - 0.5 * res
        assert value == pytest.approx(expected)
    assert (signed_clearance(np.zeros((3, 3), bool), res) == 1e3).all()


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 30), st.integers(1, 30), st.sampled_from([0.05, 0.1, 0.25]), st.integers(0, 2**31 - 1))
def test_compiled_grid_sample_gives_the_numpy_bytes(ny, nx, res, seed):
    """Grid.sample's numba kernel (2-D float64 fields) is the numpy code to the last bit, inside and
    outside the grid and on 1-cell-wide grids."""
    from testbed import compiled_kernels

    kernels = compiled_kernels.load("testbed.geometry_kernels", "TESTBED_GEOMETRY_NUMBA")
    if kernels is None:
        pytest.skip("numba is not installed or is switched off")
    rng = np.random.default_rng(seed)
    grid = Grid(tuple(rng.normal(0, 3, 2)), res, (ny, nx))
    values = rng.normal(0, 10, (ny, nx))
    points = rng.uniform(-3, 3 + max(nx, ny) * res, (200, 2)) + grid.origin
    out = np.empty(len(points))
    kernels.bilinear(values, grid.origin[0], grid.origin[1], res, points, out)
    np.testing.assert_array_equal(out, grid._sample_numpy(values, points))
    np.testing.assert_array_equal(grid.sample(values, points), out)
