"""The fit's explicit surface Jacobian (`ccjax/_fit/jacobian.py`) against the evaluator's own derivative."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccjax
from ccjax._fit.jacobian import ChartProbes, face_supports, probed_surface_points, sparse_rows_apply, vertex_colours
from ccjax._fit.residuals import surface_points

from helpers import shape
from meshgen import pole


def _cases():
    yield "spot", shape("spot")
    yield "pole7 (triangles, boundary)", pole(7)
    yield "edgecorner (boundary corners)", shape("edgecorner", boundary="edge_and_corner")


@pytest.mark.parametrize("name", [pytest.param("spot", marks=pytest.mark.slow),  # ~14 s
                                  pytest.param("pole7 (triangles, boundary)", marks=pytest.mark.slow),
                                  "edgecorner (boundary corners)"])
def test_probed_rows_equal_the_evaluator(x64, name):
    mesh, positions = dict(_cases())[name]
    probes = ChartProbes(mesh, np.float64)
    evaluator = ccjax.LimitEvaluator(mesh)
    rng = np.random.default_rng(0)
    n = 400
    chart = rng.integers(0, evaluator.n_charts, n)
    uv = rng.uniform(-0.2, 1.2, (n, 2))  # also outside the chart: the tangent-plane extension
    points = jnp.asarray(positions)
    tangent = jnp.asarray(rng.normal(size=positions.shape))
    tangent_uv = jnp.asarray(rng.normal(size=uv.shape))

    def probed(p, t):
        return probed_surface_points(evaluator, probes.probes, probes.supports, p, jnp.asarray(chart), t)[0]

    def reference(p, t):
        return surface_points(evaluator, p, jnp.asarray(chart), t)

    args, tangents = (points, jnp.asarray(uv)), (tangent, tangent_uv)
    value, jvp = jax.jvp(probed, args, tangents)
    ref_value, ref_jvp = jax.jvp(reference, args, tangents)
    scale = float(jnp.abs(ref_jvp).max())
    # the same evaluation, fused differently by XLA (under jvp): equal to the last bits
    assert float(jnp.abs(value - ref_value).max()) <= 1e-15 * float(jnp.abs(ref_value).max())
    assert float(jnp.abs(jvp - ref_jvp).max()) < 1e-13 * scale
    cotangent = jnp.asarray(rng.normal(size=(n, 3)))
    vjp = jax.vjp(probed, *args)[1](cotangent)
    ref_vjp = jax.vjp(reference, *args)[1](cotangent)
    for a, b in zip(vjp, ref_vjp):
        assert float(jnp.abs(a - b).max()) < 1e-13 * float(jnp.abs(b).max())


def test_colours_separate_every_support():
    mesh, _ = shape("spot")
    support = face_supports(mesh)
    colour = vertex_colours(support)
    face = np.repeat(np.arange(mesh.n_faces), np.diff(support.indptr))
    pairs = np.unique(np.stack([face, colour[support.indices]], axis=1), axis=0)
    assert len(pairs) == support.nnz  # no face sees one colour twice
    assert colour.max() + 1 <= 2 * np.diff(support.indptr).max()  # few colours: about the largest support


def test_sparse_rows_apply_and_transpose():
    rng = np.random.default_rng(1)
    n, k, n_charts, n_vertices = 7, 3, 4, 5
    weights = jnp.asarray(rng.normal(size=(n, k)))
    chart = jnp.asarray(rng.integers(0, n_charts, n))
    supports = jnp.asarray(rng.integers(0, n_vertices, (k, n_charts)))  # the vertex of colour k of each chart
    x = jnp.asarray(rng.normal(size=(n_vertices, 2)), weights.dtype)
    dense = np.zeros((n, n_vertices))
    index = np.asarray(supports)[:, np.asarray(chart)].T  # (n, k): the vertex of each point's colours
    np.add.at(dense, (np.repeat(np.arange(n), k), index.ravel()), np.asarray(weights).ravel())
    np.testing.assert_allclose(sparse_rows_apply(weights, chart, supports, x), dense @ np.asarray(x), rtol=1e-6)
    y = jnp.asarray(rng.normal(size=(n, 2)), weights.dtype)
    transposed = jax.linear_transpose(lambda v: sparse_rows_apply(weights, chart, supports, v), x)(y)[0]
    np.testing.assert_allclose(transposed, dense.T @ np.asarray(y), rtol=1e-5, atol=1e-6)


def test_extension_past_an_extraordinary_corner_stays_near_the_surface():
    """At a chart corner on a valence-7 vertex the tangents in the chart's `(u, v)` are unbounded; the fit's
    surface model extends the surface from `TANGENT_INSET` inside the chart, so a point just past the corner stays
    about as near the corner as it is far in `(u, v)`, not thousands of times farther (`residuals.TANGENT_INSET`)."""
    mesh, positions = pole(7)
    evaluator = ccjax.LimitEvaluator(mesh)
    n_charts = evaluator.n_charts
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    chart = np.repeat(np.arange(n_charts), 4)
    uv = np.tile(corners, (n_charts, 1))
    exact = evaluator.evaluate(jnp.asarray(positions), jnp.asarray(chart), jnp.asarray(uv[:, 0]),
                               jnp.asarray(uv[:, 1]), derivatives=1)
    speed = np.linalg.norm(np.asarray(exact.du), axis=1)
    worst = int(np.argmax(speed))
    assert speed[worst] > 20 * np.median(speed)  # the singular corner is there
    outward = np.where(uv[worst] == 0.0, -1.0, 1.0) * 0.01
    point = surface_points(evaluator, jnp.asarray(positions), jnp.asarray(chart[worst:worst + 1]),
                           jnp.asarray([uv[worst] + outward]))  # the model probed_surface_points matches (above)
    distance = np.linalg.norm(np.asarray(point)[0] - np.asarray(exact.position)[worst])
    assert distance < 5 * 0.02 * np.median(speed)  # |offset| + inset ~ 0.015 chart, at ordinary speed
