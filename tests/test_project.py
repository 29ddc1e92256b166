"""Closest points on the limit surface (`ccjax.project`): agreement with a brute-force search on a dense
sampling of the exact surface (smooth and creased cages), queries on the surface return themselves, and exact
derivatives of foot points and distances (implicit differentiation) under jvp, vjp/grad, vmap and jit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import diagonal, grid, shape
from scipy.spatial import cKDTree

import ccjax
from ccjax import InputError, LimitEvaluator

N = 256  # queries per call: one compilation per evaluator


def _dense(ev, x, per_side=64):
    """The exact surface at `per_side^2` points of every chart (cell centres)."""
    g = (np.arange(per_side) + 0.5) / per_side
    u, v = np.meshgrid(g, g, indexing="ij")
    chart = np.repeat(np.arange(ev.n_charts), per_side**2)
    u, v = np.tile(u.ravel(), ev.n_charts), np.tile(v.ravel(), ev.n_charts)
    keep = ~np.asarray(ev.chart_hole)[chart]
    return np.asarray(ev(jnp.asarray(x), chart[keep], u[keep], v[keep]))


def _queries(ev, x, scale, seed):
    rng = np.random.default_rng(seed)
    chart = rng.integers(0, ev.n_charts, N)
    u, v = rng.random(N), rng.random(N)
    on_surface = np.asarray(ev(jnp.asarray(x), chart, u, v))
    return on_surface, on_surface + scale * diagonal(x) * rng.normal(size=(N, 3))


@pytest.fixture(scope="module")
def projector():
    return jax.jit(lambda e, p, q: ccjax.project(e, p, q))


@pytest.mark.parametrize("name", ["spot", "cubes_infsharp"])
def test_foot_points_agree_with_a_brute_force_search_and_surface_points_return_themselves(name, projector, x64):
    """Within 1e-6 of the diagonal of the closest point of a dense sampling (less its sampling error,
    bounded by the distance to it); on a creased cage many foot points lie on the creases."""
    mesh, x = shape(name)
    ev = LimitEvaluator(mesh)
    surface, queries = _queries(ev, x, 0.01, seed=1)
    result = projector(ev, jnp.asarray(x), jnp.asarray(queries))
    dense = _dense(ev, x)
    brute, nearest = cKDTree(dense).query(queries)
    spacing = cKDTree(dense).query(dense, k=2)[0][:, 1].max()
    distance = np.asarray(result.distance)
    assert (distance <= brute + 1e-6 * diagonal(x)).all()  # never worse than the sampling
    assert (brute - distance <= spacing**2 / diagonal(x) + 1e-6 * diagonal(x)).mean() > 0.99
    foot = np.asarray(result.foot_points)
    np.testing.assert_allclose(np.linalg.norm(foot - queries, axis=1), distance, atol=1e-12)
    np.testing.assert_allclose(ev(jnp.asarray(x), result.chart, result.u, result.v), foot, atol=1e-12)
    back = projector(ev, jnp.asarray(x), jnp.asarray(surface))
    assert float(back.distance.max()) < 1e-9 * diagonal(x)
    np.testing.assert_allclose(back.foot_points, surface, atol=1e-9 * diagonal(x))


@pytest.fixture(scope="module")
def bumpy_grid():
    """An open 4x4 grid with a bump, boundary corners interpolated (regular patches everywhere), queries on
    both sides and beyond the boundary (foot points held on it)."""
    faces, flat = grid(4, 4)
    mesh = ccjax.Mesh(faces, len(flat), boundary="edge_and_corner")
    x = flat + np.stack([0 * flat[:, 0], 0 * flat[:, 0], 0.4 * np.sin(flat[:, 0]) * np.cos(0.7 * flat[:, 1])], 1)
    rng = np.random.default_rng(3)
    queries = np.concatenate([rng.uniform([0.5, 0.5, -0.5], [3.5, 3.5, 0.5], (N - 16, 3)),
                              rng.uniform([4.2, 1.0, -0.2], [4.6, 3.0, 0.2], (16, 3))])
    return LimitEvaluator(mesh), x, queries


def test_derivatives_equal_finite_differences_and_transpose(bumpy_grid, x64):
    ev, x, queries = bumpy_grid
    points, q = jnp.asarray(x), jnp.asarray(queries)
    rng = np.random.default_rng(0)
    tp, tq = jnp.asarray(rng.normal(size=x.shape)), jnp.asarray(rng.normal(size=queries.shape))

    def outputs(p, q):
        r = ccjax.project(ev, p, q)
        return r.foot_points, r.distance

    solve = jax.jit(outputs)
    _, (d_foot, d_distance) = jax.jit(lambda p, q: jax.jvp(outputs, (p, q), (tp, tq)))(points, q)
    eps = 1e-6
    (fp, dp), (fm, dm) = solve(points + eps * tp, q + eps * tq), solve(points - eps * tp, q - eps * tq)
    np.testing.assert_allclose(d_foot, (fp - fm) / (2 * eps), atol=1e-6)
    np.testing.assert_allclose(d_distance, (dp - dm) / (2 * eps), atol=1e-6)
    held = np.asarray(ccjax.project(ev, points, q).u) == 1.0  # queries beyond the boundary u = 1 of their chart
    assert held[-16:].mean() > 0.5
    # vjp/grad: <grad, t> equals the directional derivative.
    w = jnp.asarray(rng.normal(size=queries.shape[:1]))
    loss = lambda p, q: jnp.sum(outputs(p, q)[1] * w)
    gp, gq = jax.jit(jax.grad(loss, argnums=(0, 1)))(points, q)
    np.testing.assert_allclose(jnp.sum(gp * tp) + jnp.sum(gq * tq), jnp.sum(d_distance * w), rtol=1e-10)


def test_vmap_over_query_sets_equals_one_at_a_time(bumpy_grid):
    ev, x, queries = bumpy_grid
    points = jnp.asarray(x, jnp.float32)
    batch = jnp.asarray(np.stack([queries, queries[::-1]]), jnp.float32)
    batched = jax.jit(jax.vmap(lambda q: ccjax.project(ev, points, q).foot_points))(batch)
    single = ccjax.project(ev, points, batch[1]).foot_points
    np.testing.assert_allclose(batched[1], single, atol=1e-5)
    assert batched.dtype == jnp.float32


def test_bad_input_is_rejected(bumpy_grid):
    ev, x, queries = bumpy_grid
    with pytest.raises(InputError, match="queries must have shape"):
        ccjax.project(ev, x, queries[:, :2])
    with pytest.raises(InputError, match="points must have shape"):
        ccjax.project(ev, x[:3], queries)
    bad = queries.copy()
    bad[5, 1] = np.nan
    with pytest.raises(InputError, match="finite"):
        ccjax.project(ev, x, bad)
