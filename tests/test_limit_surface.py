"""`LimitSurface`: equal to the limit operator and the evaluator, the sharpness path equal to the limit
stencils of the tagged mesh, quadrature, curvature of a known surface, area-uniform reparameterised sampling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import grid, shape, torus

import ccjax
from ccjax._ptex import PtexCharts


@pytest.fixture(scope="module")
def cube():
    with jax.enable_x64(True):
        mesh, positions = shape("cube")
        rng = np.random.default_rng(0)
        x = jnp.asarray(positions * rng.uniform(0.7, 1.3, 3)[None, :] + 0.1 * rng.normal(size=positions.shape))
        return mesh, x, ccjax.LimitSurface(mesh, levels=2, quadrature=(2, 4))


def test_positions_and_normals_are_the_limit_operators(cube, x64):
    mesh, x, surf = cube
    reference = ccjax.limit_operator(mesh, 2)
    np.testing.assert_allclose(np.asarray(surf(x)), np.asarray(reference.positions(x)), atol=1e-13)
    np.testing.assert_allclose(np.asarray(surf.normals(x)), np.asarray(reference.normals(x)), atol=1e-13)
    xs = jnp.stack([x, 2.0 * x])
    np.testing.assert_allclose(np.asarray(surf(xs)[1]), 2.0 * np.asarray(surf(x)), atol=1e-13)
    assert surf.faces.shape == (96, 4) and surf.n_vertices == 8


def test_sharpness_path_equals_the_limit_stencils_of_the_tagged_mesh(x64):
    mesh, positions = shape("chaikin2")  # Chaikin creasing, boundaries; its own tags reach 3.5
    surf = ccjax.LimitSurface(mesh, levels=2, evaluator=False)
    x = jnp.asarray(positions)
    rng = np.random.default_rng(4)
    edges = rng.uniform(0.0, 2.0, mesh.n_edges) * (rng.random(mesh.n_edges) < 0.5)
    vertices = rng.uniform(0.0, 2.0, mesh.n_vertices) * (rng.random(mesh.n_vertices) < 0.3)
    tagged = mesh.with_tags(edge_sharpness=edges, vertex_sharpness=vertices)
    expected = ccjax.limit_operator(tagged, 2)
    np.testing.assert_allclose(np.asarray(surf(x, edges, vertices)), np.asarray(expected.positions(x)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(surf.normals(x, edges, vertices)), np.asarray(expected.normals(x)),
                               atol=1e-12)
    # sharpness beyond the levels: concrete values are refused, traced ones clamped to the levels
    with pytest.raises(ccjax.InputError, match="needs levels >= 5"):
        surf(x, edges + 2.5, vertices)
    clamped = jax.jit(lambda s: surf(x, s, vertices))(jnp.asarray(edges + 2.5))
    np.testing.assert_allclose(np.asarray(clamped), np.asarray(surf(x, np.minimum(edges + 2.5, 2.0), vertices)),
                               atol=1e-12)
    # the mesh's own tags (up to 3.5) reach beyond 2 levels: the default call is still exact (local refinement)
    np.testing.assert_allclose(np.asarray(surf(x)), np.asarray(ccjax.limit_operator(mesh, 2).positions(x)),
                               atol=1e-13)


def test_evaluate_batches_and_equals_the_evaluator(cube, x64):
    mesh, x, surf = cube
    rng = np.random.default_rng(1)
    chart, u, v = rng.integers(0, 6, 16), rng.random(16), rng.random(16)
    xs = jnp.stack([x, x + 1.0])
    out = surf.evaluate(xs, chart, u, v, derivatives=2)
    reference = ccjax.LimitEvaluator(mesh).evaluate(x + 1.0, chart, u, v, derivatives=2)
    assert out.duu.shape == (2, 16, 3)
    for got, want in zip(out, reference):
        np.testing.assert_allclose(np.asarray(got[1]), np.asarray(want), atol=1e-12)


def test_quadrature_volume_is_exact_on_regular_patches_and_area_converges(x64):
    faces, positions = torus(6, 8)
    mesh = ccjax.Mesh(faces)
    x = jnp.asarray(positions)
    low = ccjax.LimitSurface(mesh, levels=3, sharpness=False, quadrature=(1, 4))
    high = ccjax.LimitSurface(mesh, levels=0, sharpness=False, quadrature=(1, 6))
    # p . (du x dv) is a polynomial of degree 7 per parameter on bicubic patches: 4 Gauss points are exact
    np.testing.assert_allclose(float(low.volume(x)), float(high.volume(x)), rtol=1e-13)
    # the mesh of limit points at level 3 approaches the limit surface's area and volume
    fine = low(x)
    assert abs(float(ccjax.surface_area(fine, low.faces)) / float(low.area(x)) - 1) < 5e-3
    assert abs(float(ccjax.enclosed_volume(fine, low.faces)) / float(low.volume(x)) - 1) < 5e-3
    energy = float(low.thin_plate_energy(x))
    assert energy > 0
    # invariant under translation, quadratic in scale
    np.testing.assert_allclose(float(low.thin_plate_energy(2.0 * x + 3.0)), 4.0 * energy, rtol=1e-12)


def test_curvature_of_a_paraboloid(x64):
    """Cubic B-splines reproduce quadratics: control points on z = a r^2 give the limit z = a r^2 + 2a/3 on
    interior patches, whose mean and Gaussian curvatures are known in closed form."""
    faces, positions = grid(8, 8)
    a = 0.15
    centre = positions[:, :2].mean(axis=0)
    r2 = np.sum((positions[:, :2] - centre) ** 2, axis=1)
    x = jnp.asarray(np.column_stack([positions[:, :2], a * r2]))
    surf = ccjax.LimitSurface(ccjax.Mesh(faces), levels=0, sharpness=False)
    i, j = np.meshgrid(np.arange(2, 6), np.arange(2, 6), indexing="ij")  # interior faces: regular patches
    chart = np.repeat((i * 8 + j).reshape(-1), 4)
    rng = np.random.default_rng(2)
    u, v = rng.random(chart.size), rng.random(chart.size)
    c = surf.curvature(x, chart, u, v)
    p = np.asarray(surf.evaluate(x, chart, u, v, derivatives=0).position)
    rho2 = np.sum((p[:, :2] - centre) ** 2, axis=1)
    np.testing.assert_allclose(p[:, 2], a * rho2 + 2 * a / 3, atol=1e-12)
    w = 1 + 4 * a * a * rho2
    np.testing.assert_allclose(np.asarray(c.gaussian), 4 * a * a / w**2, rtol=1e-10)
    # the surface curves toward its (upward) normal: negative mean curvature in ccjax's convention
    np.testing.assert_allclose(np.asarray(c.mean), -a * (2 + 4 * a * a * rho2) / w**1.5, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(c.normal[:, 2]), 1 / np.sqrt(w), rtol=1e-10)


@pytest.mark.slow  # ~15 s of compiles (sampling, its gradients, quadrature)
def test_sample_is_area_uniform_and_reparameterised(cube, x64):
    mesh, x, surf = cube
    n = 4000
    s = surf.sample(x, jax.random.key(0), n)
    area = float(surf.area(x))
    assert s.position.shape == (n, 3) and s.weight.shape == (n,)
    assert abs(float(jnp.sum(s.weight)) / area - 1) < 0.01
    # uniform in area: each chart receives its share of the samples
    chart_area = np.bincount(np.asarray(surf.quad_chart), weights=np.asarray(
        jnp.linalg.norm(jnp.cross(*surf.evaluate(x, surf.quad_chart, surf.quad_u, surf.quad_v)[1:]), axis=-1)
        * surf.quad_weight))
    counts = np.bincount(np.asarray(s.chart), minlength=6)
    expected = n * chart_area / chart_area.sum()
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected))
    # the centroid of the samples is the surface's centroid
    centroid = np.asarray(jnp.sum(s.weight[:, None] * s.position, axis=0)) / area
    np.testing.assert_allclose(np.asarray(jnp.mean(s.position, axis=0)), centroid, atol=0.04)
    # positions are differentiable in the control points (the parameters are fixed draws)
    w = jnp.asarray(np.random.default_rng(3).normal(size=(n, 3)))
    grad = jax.grad(lambda x: jnp.sum(w * surf.sample(x, jax.random.key(0), n).position))(x)
    _, vjp = jax.vjp(lambda x: surf.evaluate(x, s.chart, s.u, s.v, derivatives=0).position, x)
    np.testing.assert_allclose(np.asarray(grad), np.asarray(vjp(w)[0]), atol=1e-9)
    # the sum of the weights is an unbiased estimate of the area, its gradient of the area's gradient
    g_estimate = jax.grad(lambda x: jnp.sum(surf.sample(x, jax.random.key(0), n).weight))(x)
    direction, h = jnp.asarray(np.random.default_rng(4).normal(size=x.shape)), 1e-5
    slope = (float(surf.area(x + h * direction)) - float(surf.area(x - h * direction))) / (2 * h)
    assert abs(float(jnp.sum(g_estimate * direction)) / slope - 1) < 0.05
    batched = jax.eval_shape(lambda x: surf.sample(x, jax.random.key(1), 10), jnp.stack([x, x]))
    assert batched.position.shape == (2, 10, 3) and batched.weight.shape == (2, 10)


def test_creased_cages_are_exact_and_unsupported_options_say_why(x64):
    mesh, positions = shape("cube_creases2")  # infinitely sharp creases
    surf = ccjax.LimitSurface(mesh, levels=2)
    x = jnp.asarray(positions)
    vertex, chart, u, v = PtexCharts(mesh).vertex_charts(2)  # the level-2 vertices pushed to the limit ...
    np.testing.assert_allclose(np.asarray(surf(x))[vertex], np.asarray(surf.evaluator(x, chart, u, v)), atol=1e-13)
    samples = surf.sample(x, jax.random.key(0), 64)
    np.testing.assert_allclose(np.asarray(samples.position),
                               np.asarray(surf.evaluator(x, samples.chart, samples.u, samples.v)), atol=1e-13)
    plain = ccjax.LimitSurface(shape("cube")[0], levels=1, sharpness=False, evaluator=False)
    x = jnp.asarray(shape("cube")[1])
    with pytest.raises(ccjax.InputError, match="sharpness=False"):
        plain(x, edge_sharpness=np.zeros(12))
    with pytest.raises(NotImplementedError, match="evaluator=False"):
        plain.area(x)
    with pytest.raises(ccjax.InputError, match=r"\(\*batch, 8, d\)"):
        plain(x[:3])
