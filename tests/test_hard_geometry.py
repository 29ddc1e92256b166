"""Numerically hard geometry: cages at 1e-8 and 1e8 scale (results scale-equivariant), slivers, nearly coincident
vertices and faces folded over: finite results everywhere, unit normals where the surface has a tangent plane."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccjax
from ccjax._operators.vectors import safe_normalize
from helpers import grid, shape

SCALES = (1e-8, 1e8, 2.0**-27, 2.0**27)  # scaling by a power of two commutes with every rounding: exact


def _charts(mesh, n=64, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, mesh.n_ptex_faces, n), rng.random(n), rng.random(n)


@pytest.mark.slow  # ~9 s a dtype (the default run keeps the hard cages and the float32 normalisation)
@pytest.mark.parametrize("x64", [False, True])
def test_results_are_scale_equivariant(x64):
    mesh, positions = shape("nonquads")  # triangles, quads and n-gons, extraordinary vertices, a boundary
    chart, u, v = _charts(mesh)
    with jax.enable_x64(x64):
        dtype = np.float64 if x64 else np.float32
        eps = float(np.finfo(dtype).eps)
        op = ccjax.subdivision_operator(mesh, 2)
        lim = ccjax.limit_operator(mesh, 1)
        ev = ccjax.LimitEvaluator(mesh)

        def everything(points):
            points = points.astype(dtype)
            result = ev.evaluate(points, chart, u.astype(dtype), v.astype(dtype), derivatives=2)
            return ([op(points), lim.positions(points), *result],
                    [lim.normals(points), ev.normals(points, chart, u.astype(dtype), v.astype(dtype))])

        values, normals = everything(positions)
        for scale in SCALES:
            # A decimal scale rounds the input once (relative eps), and second derivatives amplify that.
            rtol = 4 * eps if np.log2(scale) == round(np.log2(scale)) else 100 * eps
            scaled_values, scaled_normals = everything(positions * scale)
            for k, (got, expected) in enumerate(zip(scaled_values, values)):
                got, expected = np.asarray(got, np.float64) / scale, np.asarray(expected, np.float64)
                assert np.isfinite(got).all()
                # Second derivatives (the last three) are read off rounded rows of the refined cage (the
                # evaluator's `T0`, up to 2 levels deep around irregular vertices): cells 4x smaller make them
                # 16x second differences of rounded rows (observed up to ~230 eps of their largest value).
                factor = 16 if k >= len(values) - 3 else 1
                np.testing.assert_allclose(got, expected, rtol=0, atol=factor * rtol * np.abs(expected).max())
            for got, expected in zip(scaled_normals, normals):
                np.testing.assert_allclose(np.asarray(got), np.asarray(expected), atol=10 * rtol)
                np.testing.assert_allclose(np.linalg.norm(np.asarray(got), axis=1), 1.0, atol=8 * eps)
    _, refined = ccjax.subdivide(mesh, positions, 2)
    for scale in (1e-300, 1e-8, 1e8, 1e300):  # host float64: exactly linear
        np.testing.assert_allclose(ccjax.subdivide(mesh, positions * scale, 2)[1] / scale, refined, rtol=1e-14,
                                   atol=1e-14)


@pytest.mark.parametrize("magnitude", [1e-30, 1e-20, 1e20, 1e30])
def test_normalising_tiny_and_huge_vectors_in_float32(magnitude):
    # |v|^2 underflowed (1e-20 -> 1e-40 flushes to 0) or overflowed (1e20 -> inf): zero normals silently.
    v = jnp.asarray([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]], jnp.float32) * magnitude
    np.testing.assert_allclose(np.asarray(safe_normalize(v)), [[0.6, 0.8, 0.0], [0.0, 0.0, 0.0]], atol=1e-6)
    grad = jax.grad(lambda x: safe_normalize(x)[0, 0])(v)
    assert np.isfinite(np.asarray(grad)).all()


def _hard_cages():
    """A grid with a row of sliver quads (1e-9 wide), one with two vertices 1e-12 apart, one with a face folded
    over its neighbour, and a cube with one vertex pushed through the opposite face."""
    faces, flat = grid(4, 4)
    mesh = ccjax.Mesh(faces, len(flat))
    sliver = flat.copy()
    sliver[sliver[:, 0] >= 2, 0] -= 1 - 1e-9  # column x = 1 and x = 2 now 1e-9 apart: a row of slivers
    close = flat.copy()
    close[12] = close[7] + 1e-12 * np.array([1.0, 1.0, 0.0])  # edge (7, 12) of length 1e-12
    folded = flat.copy()
    folded[12] = [0.5, 0.5, 0.2]  # pulls the face at (2, 2) over its neighbours
    cube, cube_positions = shape("cube")
    inverted = cube_positions.copy()
    inverted[0] = -0.9 * inverted[0]  # through the cube
    return [("sliver", mesh, sliver), ("coincident", mesh, close), ("folded", mesh, folded),
            ("inverted", cube, inverted)]


@pytest.mark.parametrize("name, mesh, positions", _hard_cages(), ids=[c[0] for c in _hard_cages()])
def test_hard_cages_give_finite_surfaces_and_normals(name, mesh, positions):
    _, refined = ccjax.subdivide(mesh, positions, 3)
    assert np.isfinite(refined).all()
    points = positions.astype(np.float32)
    lim = ccjax.limit_operator(mesh, 2)
    normals = np.asarray(lim.normals(points))
    assert np.isfinite(np.asarray(lim.positions(points))).all() and np.isfinite(normals).all()
    length = np.linalg.norm(normals, axis=1)
    assert np.all((np.abs(length - 1) < 1e-5) | (length == 0))  # unit, or zero where there is no tangent plane
    ev = ccjax.LimitEvaluator(mesh)
    chart, u, v = _charts(mesh, 256)
    for value in ev.evaluate(points, chart, u, v, derivatives=2):
        assert np.isfinite(np.asarray(value)).all()
    length = np.linalg.norm(np.asarray(ev.normals(points, chart, u, v)), axis=1)
    assert np.all((np.abs(length - 1) < 1e-5) | (length == 0))
