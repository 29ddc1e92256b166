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


@pytest.fixture(scope="module")
def projector():
    return jax.jit(lambda e, p, q: ccjax.project(e, p, q))


def _positions(ev, x, chart, u, v, size=1 << 15):
    """`ev(x, chart, u, v)` in padded chunks of `size` points: one compilation for every call of a test."""
    n = len(chart)
    pad = -n % size
    chart, u, v = (np.concatenate([np.asarray(a), np.repeat(np.asarray(a)[:1], pad)]) for a in (chart, u, v))
    out = [np.asarray(ev(jnp.asarray(x), chart[k : k + size], u[k : k + size], v[k : k + size]))
           for k in range(0, n + pad, size)]
    return np.concatenate(out)[:n]


def _brute_force(ev, x, queries, per_side=32, candidates=4, side=17, rounds=7):
    """Derivative-free closest points (no Newton, no chart walk): the `candidates` nearest samples of a dense
    sampling (`per_side^2` per chart), then in each sample's chart a `side x side` grid search on a window
    around the best point so far, shrunk 4x per round (final spacing ~1e-6 of a chart).

    **Returns:** `(distance (n,), foot (n, 3))`."""
    g = (np.arange(per_side) + 0.5) / per_side
    u, v = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    chart = np.repeat(np.arange(ev.n_charts), per_side**2)
    u, v = np.tile(u, ev.n_charts), np.tile(v, ev.n_charts)
    keep = ~np.asarray(ev.chart_hole)[chart]
    chart, u, v = chart[keep], u[keep], v[keep]
    dense = _positions(ev, x, chart, u, v)
    _, index = cKDTree(dense).query(queries, k=candidates)  # (n, k)
    c, cu, cv = chart[index].ravel(), u[index].ravel(), v[index].ravel()
    q = np.repeat(queries, candidates, axis=0)
    offsets = np.linspace(-1, 1, side)
    ou, ov = (a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij"))
    width = 1.0 / per_side
    for _ in range(rounds):
        uu = np.clip(cu[:, None] + width * ou, 0, 1).ravel()
        vv = np.clip(cv[:, None] + width * ov, 0, 1).ravel()
        p = _positions(ev, x, np.repeat(c, side * side), uu, vv).reshape(len(c), side * side, 3)
        best = np.argmin(np.sum((p - q[:, None]) ** 2, axis=2), axis=1)
        cu, cv = uu.reshape(len(c), -1)[np.arange(len(c)), best], vv.reshape(len(c), -1)[np.arange(len(c)), best]
        width /= 4
    foot = _positions(ev, x, c, cu, cv).reshape(len(queries), candidates, 3)
    distance = np.linalg.norm(foot - queries[:, None], axis=2)
    pick = np.argmin(distance, axis=1)
    return distance[np.arange(len(queries)), pick], foot[np.arange(len(queries)), pick]


def _check_against_brute_force(name, projector):
    """Foot points and distances within 1e-6 of the diagonal of a brute-force search (never worse); the
    results are on the surface; queries on the surface return themselves."""
    mesh, x = shape(name)
    ev = LimitEvaluator(mesh)
    rng = np.random.default_rng(1)
    chart, u, v = rng.integers(0, ev.n_charts, N), rng.random(N), rng.random(N)
    keep = ~np.asarray(ev.chart_hole)[chart]
    surface = _positions(ev, x, chart[keep], u[keep], v[keep])
    queries = surface + 0.01 * diagonal(x) * rng.normal(size=surface.shape)
    result = projector(ev, jnp.asarray(x), jnp.asarray(queries))
    brute, brute_foot = _brute_force(ev, x, queries)
    distance, foot = np.asarray(result.distance), np.asarray(result.foot_points)
    tol = 1e-6 * diagonal(x)
    assert (distance <= brute + tol).all()  # never worse than the search
    assert (np.abs(distance - brute) <= tol).all()
    assert (np.linalg.norm(foot - brute_foot, axis=1) <= tol).mean() > 0.99  # unique foot points
    np.testing.assert_allclose(np.linalg.norm(foot - queries, axis=1), distance, atol=1e-12)
    np.testing.assert_allclose(_positions(ev, x, result.chart, result.u, result.v), foot, atol=1e-12)
    back = projector(ev, jnp.asarray(x), jnp.asarray(surface))
    assert float(back.distance.max()) < 1e-9 * diagonal(x)
    np.testing.assert_allclose(back.foot_points, surface, atol=1e-9 * diagonal(x))


def test_foot_points_agree_with_a_brute_force_search_on_a_creased_cage(projector, x64):
    """Infinitely sharp creases and corners: many foot points lie on the creases; queries inside the solid
    near an edge have a local closest point on each face."""
    _check_against_brute_force("cubes_infsharp", projector)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["spot", "cubes_semisharp"])  # catmark_car: see project's docstring
def test_foot_points_agree_with_a_brute_force_search(name, projector, x64):
    _check_against_brute_force(name, projector)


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


@pytest.mark.parametrize("forward", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_derivatives_equal_finite_differences_and_transpose(bumpy_grid, forward, x64):
    ev, x, queries = bumpy_grid
    points, q = jnp.asarray(x), jnp.asarray(queries)
    rng = np.random.default_rng(0)
    tp, tq = jnp.asarray(rng.normal(size=x.shape)), jnp.asarray(rng.normal(size=queries.shape))

    def outputs(p, q):
        r = ccjax.project(ev, p, q)
        return r.foot_points, r.distance, r.u

    solve = jax.jit(outputs)
    eps = 1e-6
    (fp, dp, _), (fm, dm, _) = solve(points + eps * tp, q + eps * tq), solve(points - eps * tp, q - eps * tq)
    # Reverse mode (the implicit tangent, linearised and transposed) against the central differences, for the
    # foot points and the distances under random weights: <vjp(w), t> = <w, (f(+eps t) - f(-eps t)) / 2 eps>.
    wf, wd = jnp.asarray(rng.normal(size=queries.shape)), jnp.asarray(rng.normal(size=queries.shape[:1]))
    loss = lambda p, q: (lambda f, d, u: (jnp.sum(f * wf) + jnp.sum(d * wd), u))(*outputs(p, q))
    (gp, gq), u = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))(points, q)
    slope = (jnp.sum((fp - fm) * wf) + jnp.sum((dp - dm) * wd)) / (2 * eps)
    np.testing.assert_allclose(jnp.sum(gp * tp) + jnp.sum(gq * tq), slope, rtol=1e-6)
    held = np.asarray(u) == 1.0  # queries beyond the boundary u = 1 of their chart
    assert held[-16:].mean() > 0.5
    if forward:  # per point: each foot point and distance (one more compilation)
        (_, _, _), (d_foot, d_distance, _) = jax.jvp(solve, (points, q), (tp, tq))
        np.testing.assert_allclose(d_foot, (fp - fm) / (2 * eps), atol=1e-6)
        np.testing.assert_allclose(d_distance, (dp - dm) / (2 * eps), atol=1e-6)


@pytest.mark.slow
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


def test_from_init_never_farther_than_the_start(bumpy_grid):
    """With `init`, every answer is at most as far as its start (steps are accepted only where they bring the
    point closer); `steps=0` returns the start itself; every step count runs one compiled program."""
    from ccjax._limit.project import _project

    ev, x, queries = bumpy_grid
    rng = np.random.default_rng(4)
    chart = rng.integers(0, ev.n_charts, N).astype(np.int32)
    u, v = rng.random(N), rng.random(N)
    start = np.asarray(ev(x, chart, u, v))
    d0 = np.linalg.norm(start - queries, axis=1)
    compiled = None
    for steps in (0, 1, 3, 16):
        r = ccjax.project(ev, x, queries, init=(chart, u, v), steps=steps)
        distance = np.asarray(r.distance)
        assert np.all(distance <= d0 * (1 + 1e-6) + 1e-6)
        if steps == 0:
            np.testing.assert_array_equal(np.asarray(r.chart), chart)
            np.testing.assert_allclose(np.asarray(r.foot_points), start, atol=1e-6)
        if steps == 16:
            assert np.mean(distance < 0.5 * d0) > 0.5  # and they do move: random starts are far off
        compiled = _project._cache_size() if compiled is None else compiled
    assert _project._cache_size() == compiled
