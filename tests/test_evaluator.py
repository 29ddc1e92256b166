"""Exact limit surface evaluation (`LimitEvaluator`): dyadic points against limit stencils, B-spline
reproduction, seams, finite differences, behaviour at extraordinary vertices, autodiff, typed results, one
compilation for equal topologies, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from helpers import bspline_basis, diagonal, shape, torus

import ccjax
from ccjax import InputError, LimitEvaluator
from ccjax._ptex import PtexCharts

# (shape, levels): valences 3 (cube), 4 (torus), 3-7 (Spot, Blub, Bob), 8 and 64 (poles, at a boundary),
# 3 and 5..12 (xord_interior), boundary extraordinary vertices (xord_boundary, tent corners), non-quads.
_slow = pytest.mark.slow
DYADIC = [
    ("cube", 4),
    pytest.param("torus", 3, marks=_slow),
    pytest.param("pole8", 3, marks=_slow),
    pytest.param("xord_interior", 2, marks=_slow),
    pytest.param("xord_boundary", 3, marks=_slow),
    pytest.param("tent", 3, marks=_slow),
    pytest.param("edgecorner", 2, marks=_slow),
    ("nonquads", 3),
    pytest.param("gregory_test2", 3, marks=_slow),
    pytest.param("spot", 2, marks=_slow),
    pytest.param("blub", 2, marks=_slow),
    pytest.param("bob", 1, marks=_slow),
    pytest.param("pole64", 1, marks=_slow),
    # creases, corners, darts, semi-sharp, Chaikin, holes, valence 2 (the host sweep in test_patch_tables covers
    # every tagged OpenSubdiv shape; test_device_evaluation_equals_the_host_stencils ties device to host)
    pytest.param("cubes_semisharp", 3, marks=_slow),
    pytest.param("chaikin1", 3, marks=_slow),
    pytest.param("dart_edgeonly", 3, marks=_slow),
    pytest.param("hole_test2", 2, marks=_slow),
    pytest.param("val2_interior", 3, marks=_slow),
]


@pytest.mark.parametrize("name, levels", DYADIC)
def test_dyadic_points_equal_limit_stencils(name, levels, x64):
    """At every dyadic parameter of level L on every chart, evaluation equals the level-L vertex pushed
    to the limit with its limit stencil (1e-6 of the bounding box diagonal; observed ~1e-15)."""
    mesh, x = shape(name)
    x = jnp.asarray(x)
    expected, params = [], []
    charts = PtexCharts(mesh)
    for level in range(1, levels + 1):
        vertex, chart, u, v = charts.vertex_charts(level)
        expected.append(np.asarray(ccjax.limit_operator(mesh, levels=level).positions(x))[vertex])
        params.append((chart, u, v))
    chart, u, v = (np.concatenate(p) for p in zip(*params))
    ev = LimitEvaluator(mesh)
    keep = ~np.asarray(ev.chart_hole)[chart]  # no surface on hole faces
    got = np.asarray(ev(x, chart[keep], u[keep], v[keep]))  # one call: one compilation
    assert np.abs(got - np.concatenate(expected)[keep]).max() < 1e-6 * diagonal(x)


def test_regular_faces_reproduce_the_bspline_formula(x64):
    faces, x = torus(7, 9)
    mesh = ccjax.Mesh(faces)
    ev = LimitEvaluator(mesh)
    rng = np.random.default_rng(0)
    f = rng.integers(0, mesh.n_faces, 300)
    u, v = rng.random(300), rng.random(300)
    p, pu, pv, puu, puv, pvv = ev.evaluate(jnp.asarray(x), f, u, v, derivatives=2)
    # Face (i, j) of the torus grid: corners (i, j), (i+1, j), (i+1, j+1), (i, j+1).
    i, j = f // 9, f % 9
    a, b = np.meshgrid(np.arange(-1, 3), np.arange(-1, 3), indexing="ij")
    ids = ((i[:, None, None] + a) % 7) * 9 + (j[:, None, None] + b) % 9  # (n, 4, 4)
    control = x[ids]
    B = np.array([[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]]) / 6.0

    def basis(t, order):
        powers = [np.stack([np.ones_like(t), t, t**2, t**3], -1), np.stack([0 * t, 1 + 0 * t, 2 * t, 3 * t**2], -1),
                  np.stack([0 * t, 0 * t, 2 + 0 * t, 6 * t], -1)]
        return powers[order] @ B

    np.testing.assert_allclose(basis(u, 0), bspline_basis(u))
    for got, (du, dv) in [(p, (0, 0)), (pu, (1, 0)), (pv, (0, 1)), (puu, (2, 0)), (puv, (1, 1)), (pvv, (0, 2))]:
        expected = np.einsum("na,nb,nabd->nd", basis(u, du), basis(v, dv), control)
        np.testing.assert_allclose(got, expected, atol=1e-12)


def _chart_seams(mesh):
    """Pairs of level-1 quads on either side of a level-1 edge that separates two charts, with the
    edge's end points in both charts' coordinates: `(chart_a, uv_a (k, 2, 2), chart_b, uv_b (k, 2, 2))`."""
    meshes, _ = ccjax.hierarchy(mesh, 1)
    frames = PtexCharts(mesh).frames(1)
    fine = meshes[1]
    coords = frames.corners().reshape(-1, 2)  # per level-1 corner
    twin = fine.corner_twin
    c = np.flatnonzero(twin >= 0)
    c = c[c < twin[c]]
    t = twin[c]
    charts = frames.chart[fine.corner_face]
    c, t = c[charts[c] != charts[t]], t[charts[c] != charts[t]]
    nxt = fine.corner_next
    # Edge of corner c runs vert(c) -> vert(next c); in the twin it runs vert(next t) -> vert(t).
    uv_a = np.stack([coords[c], coords[nxt[c]]], axis=1)
    uv_b = np.stack([coords[nxt[t]], coords[t]], axis=1)
    return charts[c], uv_a, charts[t], uv_b


@pytest.mark.parametrize("name", [pytest.param(n, marks=_slow) for n in ["spot", "pole8", "xord_boundary"]] + ["nonquads"])
def test_positions_tangents_and_normals_are_continuous_across_chart_seams(name, x64):
    mesh, x = shape(name)
    x = jnp.asarray(x)
    ev = LimitEvaluator(mesh)
    chart_a, uv_a, chart_b, uv_b = _chart_seams(mesh)
    taus = np.array([0.0, 1e-3, 0.3, 0.5, 0.999, 1.0])
    k = len(chart_a)
    ca, cb = np.repeat(chart_a, len(taus)), np.repeat(chart_b, len(taus))
    tau = np.tile(taus, k)[:, None]
    pa = np.repeat(uv_a[:, 0], len(taus), 0) * (1 - tau) + np.repeat(uv_a[:, 1], len(taus), 0) * tau
    pb = np.repeat(uv_b[:, 0], len(taus), 0) * (1 - tau) + np.repeat(uv_b[:, 1], len(taus), 0) * tau
    A = ev.evaluate(x, ca, pa[:, 0], pa[:, 1], derivatives=1)
    B = ev.evaluate(x, cb, pb[:, 0], pb[:, 1], derivatives=1)
    scale = diagonal(x)
    np.testing.assert_allclose(A.position, B.position, atol=1e-10 * scale)
    # Derivative along the edge, per unit of tau, is the same curve's derivative from both sides.
    da = np.repeat(uv_a[:, 1] - uv_a[:, 0], len(taus), 0)
    db = np.repeat(uv_b[:, 1] - uv_b[:, 0], len(taus), 0)
    along_a = da[:, :1] * A.du + da[:, 1:] * A.dv
    along_b = db[:, :1] * B.du + db[:, 1:] * B.dv
    interior = (tau[:, 0] > 0) & (tau[:, 0] < 1)  # the ends may be extraordinary vertices
    np.testing.assert_allclose(along_a[interior], along_b[interior], atol=1e-9 * scale)
    na, nb = ev.normals(x, ca, pa[:, 0], pa[:, 1]), ev.normals(x, cb, pb[:, 0], pb[:, 1])
    np.testing.assert_allclose(na[interior], nb[interior], atol=1e-9)


@pytest.mark.parametrize("name", [pytest.param("spot", marks=_slow), "xord_boundary"])
def test_finite_differences_agree_with_analytic_derivatives(name, x64):
    mesh, x = shape(name)
    x = jnp.asarray(x)
    ev = LimitEvaluator(mesh)
    rng = np.random.default_rng(3)
    n = 400
    f = rng.integers(0, mesh.n_ptex_faces, n)
    u, v = rng.uniform(0.02, 0.98, n), rng.uniform(0.02, 0.98, n)
    r = ev.evaluate(x, f, u, v, derivatives=2)
    h = 1e-6
    for name_d, first, second_u, second_v in [("u", r.du, r.duu, r.duv), ("v", r.dv, r.duv, r.dvv)]:
        du = h if name_d == "u" else 0.0
        dv = h if name_d == "v" else 0.0
        plus = ev.evaluate(x, f, u + du, v + dv, derivatives=1)
        minus = ev.evaluate(x, f, u - du, v - dv, derivatives=1)
        scale = np.abs(first).max()
        np.testing.assert_allclose((plus.position - minus.position) / (2 * h), first, atol=1e-6 * scale)
        np.testing.assert_allclose((plus.du - minus.du) / (2 * h), second_u, atol=1e-4 * np.abs(second_u).max())
        np.testing.assert_allclose((plus.dv - minus.dv) / (2 * h), second_v, atol=1e-4 * np.abs(second_v).max())


@pytest.mark.parametrize("name", [pytest.param(n, marks=_slow) for n in ["xord_interior", "xord_boundary"]] + ["cube"])
def test_normals_converge_at_extraordinary_vertices(name, x64):
    """Approaching an extraordinary vertex along the diagonal, normals converge to the value at (0, 0),
    which is finite (no NaN) and, in the interior, the limit normal of the vertex. (The rate is
    `(mu / lambda)^n` at parameter `2^-n`: slow at high valence.)"""
    mesh, x = shape(name)
    x = jnp.asarray(x)
    ev = LimitEvaluator(mesh)
    vertex, chart, u, v = PtexCharts(mesh).vertex_charts(0)
    fine = ccjax.hierarchy(mesh, 1).mesh
    # Corners of charts at base vertices (u, v in {0, 1}) that are extraordinary.
    kind_ev = fine.vertex_n_faces[vertex] != np.where(fine.is_boundary_vertex[vertex], 2, 4)
    kind_ev &= ~(fine.is_boundary_vertex[vertex] & (fine.vertex_n_faces[vertex] == 1) & (mesh.boundary == "edge_and_corner"))
    chart, u, v, vertex = chart[kind_ev], u[kind_ev], v[kind_ev], vertex[kind_ev]
    assert len(chart) > 0
    n0 = np.asarray(ev.normals(x, chart, u, v))
    assert np.isfinite(n0).all() and np.allclose(np.linalg.norm(n0, axis=1), 1.0)
    steps = 2.0 ** -np.array([4, 8, 16, 30, 45])
    m = len(chart)
    uu = np.abs(u[None] - steps[:, None]).ravel()  # step from the corner into the chart
    vv = np.abs(v[None] - steps[:, None]).ravel()
    near = np.asarray(ev.normals(x, np.tile(chart, len(steps)), uu, vv)).reshape(len(steps), m, 3)
    errors = np.linalg.norm(near - n0[None], axis=2).max(axis=1)
    assert (np.diff(errors) < 1e-6).all() and errors[-1] < 1e-3 and errors[-1] < 1e-2 * errors[0]
    if name != "xord_boundary":  # boundary vertices with >= 5 faces have no tangent plane
        lim_n = np.asarray(ccjax.limit_operator(mesh, levels=1).normals(x))[vertex]
        interior = ~fine.is_boundary_vertex[vertex]
        assert np.abs(n0 - lim_n)[interior].max(initial=0.0) < 1e-9


def _pole8_queries():
    """Pole8 (valences 3, 8 in the interior, and boundary patches), its evaluator and 64 random points, the
    first 8 at `u = v = 0`, and the random generator that drew them: `(ev, x, chart, u, v, rng)`."""
    mesh, x = shape("pole8")
    rng = np.random.default_rng(1)
    n = 64
    f = jnp.asarray(rng.integers(0, mesh.n_ptex_faces, n))
    u = jnp.asarray(rng.random(n)).at[:8].set(0.0)
    v = jnp.asarray(rng.random(n)).at[:8].set(0.0)
    return LimitEvaluator(mesh), jnp.asarray(x), f, u, v, rng


@_slow
def test_forward_mode_in_u_v_everywhere(x64):
    ev, x, f, u, v, _ = _pole8_queries()
    v = v.at[8:12].set(1.0)
    r = ev.evaluate(x, f, u, v, derivatives=2)
    # Forward mode w.r.t. (u, v), through seams and at u = v = 0 (point i depends on u[i], v[i] only).
    one, zero = jnp.ones_like(u), jnp.zeros_like(u)
    first = lambda uu, vv: ev.evaluate(x, f, uu, vv, derivatives=1)
    _, along_u = jax.jvp(first, (u, v), (one, zero))
    _, along_v = jax.jvp(first, (u, v), (zero, one))
    pairs = [(along_u.position, r.du), (along_v.position, r.dv), (along_u.du, r.duu), (along_v.du, r.duv),
             (along_v.dv, r.dvv)]
    for got, expected in pairs:
        assert bool(jnp.isfinite(got).all())
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * float(jnp.abs(expected).max()))


@_slow
def test_linear_in_control_points_under_jvp_grad_and_vmap(x64):
    ev, x, f, u, v, rng = _pole8_queries()
    n = len(f)
    r = ev.evaluate(x, f, u, v, derivatives=1)
    # Linear in the control points: jvp, vjp and vmap over control point sets.
    t = jnp.asarray(rng.normal(size=x.shape))
    _, tangent = jax.jvp(lambda p: ev.evaluate(p, f, u, v, 1).du, (x,), (t,))
    np.testing.assert_allclose(tangent, ev.evaluate(t, f, u, v, 1).du, atol=1e-12)
    g = jnp.asarray(rng.normal(size=(n, 3)))
    grad = jax.grad(lambda p: jnp.sum(ev(p, f, u, v) * g))(x)
    np.testing.assert_allclose(jnp.sum(grad * t), jnp.sum(ev(t, f, u, v) * g), rtol=1e-10)
    batch = jax.jit(jax.vmap(lambda e, p: e(p, f, u, v), in_axes=(None, 0)))(ev, jnp.stack([x, 2 * x]))
    np.testing.assert_allclose(batch[1], 2 * r.position, atol=1e-12)


@_slow
def test_inside_an_optimistix_least_squares_solve(x64):
    rng = np.random.default_rng(1)
    # Fit control points to limit samples with Levenberg-Marquardt (jvp and transposes inside). The
    # cube's map has a 3-dimensional null space (Catmull-Clark's zero eigenvalue at valence 3): check
    # the residual, not the points.
    cube, xc = shape("cube")
    cube_ev = LimitEvaluator(cube)
    cf = jnp.asarray(rng.integers(0, 6, 300))
    cu, cv = jnp.asarray(rng.random(300)), jnp.asarray(rng.random(300))
    target = cube_ev(jnp.asarray(xc), cf, cu, cv)
    start = jnp.asarray(xc) + 0.05 * jnp.asarray(rng.normal(size=xc.shape))
    solution = optx.least_squares(
        lambda p, _: cube_ev(p, cf, cu, cv) - target, optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10), start,
        max_steps=20,
    )
    assert float(jnp.abs(cube_ev(solution.value, cf, cu, cv) - target).max()) < 1e-9
    assert float(jnp.abs(cube_ev(start, cf, cu, cv) - target).max()) > 1e-2


@_slow
def test_float32_agrees_with_float64():
    mesh, x = shape("spot")
    rng = np.random.default_rng(2)
    f, u, v = rng.integers(0, mesh.n_ptex_faces, 500), rng.random(500), rng.random(500)
    u[:50] = 1e-7
    v[:50] = 0.0
    r32 = LimitEvaluator(mesh).evaluate(jnp.asarray(x, jnp.float32), f, u, v, derivatives=1)
    assert r32.position.dtype == jnp.float32
    with jax.enable_x64(True):
        r64 = LimitEvaluator(mesh).evaluate(jnp.asarray(x), f, u, v, derivatives=1)
        r64 = [np.asarray(a) for a in r64]
    for a, b in zip(r32, r64):
        np.testing.assert_allclose(a, b, atol=2e-5 * np.abs(b).max())


def test_bad_input_is_rejected_with_clear_errors():
    mesh, x = shape("cube")
    ev = LimitEvaluator(mesh)
    x = jnp.asarray(x, jnp.float32)
    with pytest.raises(InputError, match="chart index out of range.*point 1: chart 6"):
        ev(x, np.array([0, 6]), np.array([0.5, 0.5]), np.array([0.5, 0.5]))
    with pytest.raises(InputError, match="u outside"):
        ev(x, np.array([0]), np.array([1.5]), np.array([0.5]))
    with pytest.raises(InputError, match="v outside.*nan"):
        ev(x, np.array([0]), np.array([0.5]), np.array([np.nan]))
    with pytest.raises(InputError, match="equal length"):
        ev(x, np.array([0, 1]), np.array([0.5]), np.array([0.5]))
    with pytest.raises(InputError, match="integer"):
        ev(x, np.array([0.0]), np.array([0.5]), np.array([0.5]))
    with pytest.raises(InputError, match=r"points must have shape \(n_vertices, d\) = \(8, d\)"):
        ev(x[:5], np.array([0]), np.array([0.5]), np.array([0.5]))
    with pytest.raises(ValueError, match="derivatives"):
        ev.evaluate(x, np.array([0]), np.array([0.5]), np.array([0.5]), derivatives=3)
    # Inside jit, parameters and chart indices are clamped (documented).
    jitted = jax.jit(lambda e, p, ff, uu, vv: e(p, ff, uu, vv))
    clamped = jitted(ev, x, jnp.array([0, 9]), jnp.array([1.5, -2.0]), jnp.array([0.5, 0.5]))
    expected = ev(x, np.array([0, 5]), np.array([1.0, 0.0]), np.array([0.5, 0.5]))
    np.testing.assert_allclose(clamped, expected, atol=1e-6)


def test_typed_results_and_one_compilation_for_equal_meshes():
    """Evaluators of two separately built, equal meshes have one pytree structure, so one compilation serves
    both; `evaluate` returns the exported result types; a point on a hole face raises inside `jit` too."""
    (first, x), (second, _) = shape("cube"), shape("cube")
    assert first is not second
    evaluators = [LimitEvaluator(m) for m in (first, second)]
    assert jax.tree.structure(evaluators[0]) == jax.tree.structure(evaluators[1])
    x = jnp.asarray(x, jnp.float32)
    chart, u, v = jnp.array([0, 3, 5]), jnp.array([0.1, 0.5, 1.0]), jnp.array([0.0, 0.7, 0.2])
    first_derivatives = jax.jit(lambda e, p, c, a, b: e.evaluate(p, c, a, b, derivatives=1))
    results = [first_derivatives(e, x, chart, u, v) for e in evaluators]
    assert first_derivatives._cache_size() == 1
    assert all(type(r) is ccjax.LimitFirstDerivatives and r.du.shape == (3, 3) for r in results)
    np.testing.assert_array_equal(results[0].du, results[1].du)
    # Another topology (a hole) is another structure: the counter counts.
    holed = LimitEvaluator(first.with_tags(holes=[1]))
    np.testing.assert_array_equal(first_derivatives(holed, x, chart, u, v).position, results[0].position)
    assert first_derivatives._cache_size() == 2
    with pytest.raises(Exception, match="hole face"):
        jax.block_until_ready(first_derivatives(holed, x, jnp.array([0, 1, 5]), u, v))
    with pytest.raises(InputError, match=r"1 point\(s\) on charts of hole faces.*point 1: chart 1 \(face 1\)"):
        holed(x, np.array([0, 1, 5]), np.asarray(u), np.asarray(v))
    # The other result types (traced only: no more compilations).
    ev = evaluators[0]
    position, second = (jax.eval_shape(lambda k=k: ev.evaluate(x, chart, u, v, derivatives=k)) for k in (0, 2))
    assert type(position) is ccjax.LimitPosition and position.position.shape == (3, 3)
    assert type(second) is ccjax.LimitSecondDerivatives
    assert second._fields == ("position", "du", "dv", "duu", "duv", "dvv")
    assert jax.eval_shape(lambda: ev(x, chart, u, v)).shape == (3, 3)


@pytest.mark.parametrize("name", [pytest.param("cubes_infsharp", marks=_slow), "val2_interior"])
def test_device_evaluation_equals_the_host_stencils_on_creased_cages(name, x64):
    """Creases (infinite and semi-sharp), corners, valence-2 vertices, n-gons: the device kernel equals the
    host stencils of the same tables (`stencils.limit_stencils`, checked exact in `test_patch_tables`), in
    positions and all derivatives, at random points and near irregular vertices; and OpenSubdiv's derivative
    convention doubles first (quadruples second) derivatives on the charts of non-quad faces only."""
    from ccjax._limit.patch_tables import patch_tables
    from ccjax._limit.stencils import limit_stencils

    mesh, x = shape(name)
    ev = LimitEvaluator(mesh)
    rng = np.random.default_rng(4)
    n = 2000
    chart = rng.integers(0, mesh.n_ptex_faces, n)
    u, v = rng.random(n), rng.random(n)
    u[:40], v[:40] = 0.5 ** np.arange(1, 41), 0.0  # toward chart corners (irregular vertices among them)
    expected = [s @ x for s in limit_stencils(patch_tables(mesh), chart, u, v, 2)]
    evaluate = jax.jit(lambda e, p, c, a, b: (e.evaluate(p, c, a, b, 2), e.evaluate(p, c, a, b, 2, convention="opensubdiv")))
    got, osd = evaluate(ev, jnp.asarray(x), chart, u, v)
    for k, (g, e) in enumerate(zip(got, expected)):
        scale = np.abs(e).max()
        tolerance = 1e-12 if k < 3 else 1e-6  # second derivatives deep at irregular vertices are rounding noise
        np.testing.assert_allclose(g, e, atol=tolerance * scale)
    subface = mesh.face_sizes[mesh.ptex_faces()[0][chart]] != 4
    assert subface.any() == (name == "val2_interior")
    for k, (a, b) in enumerate(zip(got, osd)):
        factor = np.where(subface, 2.0 ** (0 if k == 0 else 1 if k < 3 else 2), 1.0)[:, None]
        np.testing.assert_allclose(b, a * factor, rtol=1e-15)
    with pytest.raises(ValueError, match="convention"):
        ev.evaluate(jnp.asarray(x), chart[:1], u[:1], v[:1], convention="blender")


def test_cages_without_exact_patches_before_are_evaluated_now():
    """Two quads glued along their boundary (every vertex interior with valence 2): exact limit points at the
    corners of the charts (the masks' eigenvector limits)."""
    from ccjax._limit.masks import limit_masks

    pillow = ccjax.Mesh([[0, 1, 2, 3], [3, 2, 1, 0]])
    x = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0.3], [0, 1, 0]])
    ev = LimitEvaluator(pillow, dtype=np.float32)
    got = ev(jnp.asarray(x, jnp.float32), np.arange(2), np.zeros(2), np.zeros(2))  # corner 0 of each face
    np.testing.assert_allclose(got, (limit_masks(pillow)[0] @ x)[[0, 3]], atol=1e-6)
    with pytest.raises(ValueError, match="isolation"):
        LimitEvaluator(pillow, isolation=-1)
