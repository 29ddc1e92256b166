import jax
import pytest
from helpers import diagonal, perturbed, shape

import ccjax

jax.config.update("jax_numpy_rank_promotion", "raise")

N_FIT_POINTS = 1500  # every fit on Spot uses this many points, so the solves compile once per method


@pytest.fixture
def x64():
    """Runs a test with float64 enabled (the float32 default stays tested elsewhere)."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="session")
def spot():
    """`(mesh, positions)` of Crane's Spot cage, one `Mesh` object for the session (shared compiled fits)."""
    return shape("spot")


@pytest.fixture(scope="session")
def spot_scan():
    """`(points (1500, 3), surface)`: points sampled on the bundled Spot surface, and that surface."""
    _, surface = ccjax.bundled_scan("spot")
    return ccjax.sample_surface(surface, N_FIT_POINTS, seed=1), surface


@pytest.fixture(scope="session")
def spot_start(spot, spot_scan):
    """Spot's cage smoothed and perturbed by 2% of the diagonal: the start of the recovery fits."""
    mesh, positions = spot
    return perturbed(mesh, positions, diagonal(spot_scan[0]))


@pytest.fixture(scope="session")
def lifted_fit(spot, spot_scan, spot_start):
    """The default lifted fit from `spot_start` (4 rounds: the recovery thresholds hold from round 2 on)."""
    return ccjax.fit_cage(spot[0], spot_start, spot_scan[0], ccjax.Lifted(), max_steps=4, progress=False)


@pytest.fixture(scope="session")
def closest_point_fit(spot, spot_scan, spot_start):
    """The default closest-point fit from `spot_start` (5 alternations: the thresholds hold from 3 on)."""
    return ccjax.fit_cage(spot[0], spot_start, spot_scan[0], ccjax.ClosestPoint(), max_steps=5, progress=False)


@pytest.fixture(scope="session")
def open_grid():
    """`(mesh, flat (25, 3), points (800, 3))`: an open 4x4 quad grid, flat, and points sampled on the limit
    surface of the same grid bent into a parabolic cylinder (a target of its own family)."""
    import numpy as np
    from helpers import grid

    faces, flat = grid(4, 4)
    mesh = ccjax.Mesh(faces, len(flat))
    target_cage = flat + np.stack([0 * flat[:, 0], 0 * flat[:, 0], 0.15 * (flat[:, 0] - 2) ** 2], axis=1)
    surface = ccjax.limit_surface_mesh(mesh, target_cage, levels=4)
    return mesh, flat, ccjax.sample_surface(surface, 800, seed=4)
