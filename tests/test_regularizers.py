"""Regularisation of fits (`ccjax._fit.regularizers`): option resolution, the continuation, the Laplacian."""

import numpy as np
import pytest

import ccjax
from ccjax._fit.regularizers import Regularization, resolve_regularization, umbrella_laplacian


def test_regularization_resolution():
    assert resolve_regularization(None).smoothness == 0 and resolve_regularization(None).pull == 0
    constant = resolve_regularization(0.01)
    assert constant.smoothness_at(0) == constant.smoothness_at(9) == 0.01
    default = Regularization()
    assert default.smoothness_at(0) == 0.1 and default.smoothness_at(50) == default.smoothness
    assert resolve_regularization({"pull": 0.5}).pull == 0.5
    with pytest.raises(ccjax.InputError, match="regularization"):  # (20,000-case fuzz run, seed 13, case 7937)
        resolve_regularization("smooth")


def test_bad_weights_raise():
    with pytest.raises(ValueError, match="smoothness"):
        Regularization(smoothness=-1.0)
    with pytest.raises(ValueError, match="decay"):
        Regularization(decay=0.0)


def test_umbrella_laplacian_annihilates_constants():
    mesh, positions = ccjax.sphere_cage(2)
    laplacian = umbrella_laplacian(mesh)
    assert np.abs(laplacian @ np.ones(mesh.n_vertices)).max() < 1e-12
    assert np.abs(laplacian @ positions).max() > 0.01
