"""`subdivision_operator`: values, every transform, dtypes, pytree-ness, compile sharing, errors."""

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
import scipy.sparse as sp

import ccjax
from helpers import shape


@pytest.fixture(scope="module")
def spot():
    mesh, positions = shape("spot")
    return mesh, positions, ccjax.subdivision_operator(mesh, levels=2)


def test_apply_matches_host_refinement(spot, x64):
    mesh, positions, _ = spot
    op = ccjax.subdivision_operator(mesh, levels=2)
    assert op.composite.dtype == jnp.float64
    _, expected = ccjax.subdivide(mesh, positions, 2)
    np.testing.assert_allclose(np.asarray(op(positions)), expected, rtol=0, atol=1e-13)
    np.testing.assert_allclose(op.to_scipy() @ positions, expected, atol=1e-13)


def test_float32_default(spot):
    mesh, positions, op = spot
    out = op(jnp.asarray(positions, jnp.float32))
    assert out.dtype == jnp.float32 and out.shape == (ccjax.hierarchy(mesh, 2).mesh.n_vertices, 3)
    _, expected = ccjax.subdivide(mesh, positions, 2)
    np.testing.assert_allclose(np.asarray(out), expected, atol=1e-5)


def test_shape_nnz_and_levels(spot):
    mesh, positions, op = spot
    h = ccjax.hierarchy(mesh, 2)
    assert op.shape == (h.mesh.n_vertices, mesh.n_vertices) == (2930, 188)
    assert op.nnz == op.to_scipy().nnz and op.levels == 2 == h.levels
    levels = [ccjax.StencilOperator.from_scipy(m) for m in h.matrices]
    assert levels[0].shape == (ccjax.refine(mesh)[0].n_vertices, 188)
    x = jnp.asarray(positions, jnp.float32)
    np.testing.assert_allclose(np.asarray(levels[1](levels[0](x))), np.asarray(op(x)), atol=1e-5)
    # a hierarchy given instead of a mesh is not refined again, and gives the same operator
    same = ccjax.subdivision_operator(h)
    np.testing.assert_array_equal(same.to_scipy().toarray(), op.to_scipy().toarray())
    with pytest.raises(ValueError, match="disagrees"):
        ccjax.subdivision_operator(h, levels=3)
    with pytest.raises(TypeError, match="levels is required"):
        ccjax.subdivision_operator(mesh)


def test_equal_topologies_share_one_compiled_function():
    faces, positions = shape("cube")[0].face_verts.reshape(-1, 4), shape("cube")[1]
    first = ccjax.subdivision_operator(ccjax.Mesh(faces.copy()), levels=2)
    second = ccjax.subdivision_operator(ccjax.Mesh(faces.copy()), levels=2)
    assert ccjax.Mesh(faces.copy()) == ccjax.Mesh(faces.copy())
    apply = jax.jit(lambda o, x: o(x))
    x = jnp.asarray(positions, jnp.float32)
    np.testing.assert_array_equal(np.asarray(apply(first, x)), np.asarray(apply(second, x)))
    assert apply._cache_size() == 1


def test_transpose_is_the_dense_transpose(spot):
    _, _, op = spot
    np.testing.assert_allclose(op.T.as_dense(), op.as_dense().T, atol=1e-7)
    assert op.T.shape == (188, 2930)
    assert op.T.T.shape == op.shape
    # reverse mode chains the per-level transposes: fewer weights than the composite's transpose
    assert len(op.T.layout.tables) == 2 and op.T.nnz < op.nnz


def test_vjp_uses_the_transposed_table_and_no_scatter(spot):
    _, positions, op = spot
    x = jnp.asarray(positions, jnp.float32)
    cotangent = jnp.asarray(np.random.default_rng(0).normal(size=(2930, 3)), jnp.float32)
    _, pullback = jax.vjp(op, x)
    np.testing.assert_allclose(np.asarray(pullback(cotangent)[0]), op.as_dense().T @ np.asarray(cotangent), rtol=1e-4, atol=1e-4)
    jaxpr = jax.make_jaxpr(lambda c: jax.vjp(op, x)[1](c))(cotangent)
    text = str(jaxpr)
    assert "scatter" not in text and "ccjax_stencil_apply" in text
    lowered = jax.jit(lambda c: jax.vjp(op, x)[1](c)).lower(cotangent).as_text()
    assert "scatter" not in lowered


def test_jvp_and_grad_match_finite_differences(spot, x64):
    mesh, positions, _ = spot
    op = ccjax.subdivision_operator(mesh, levels=2)
    rng = np.random.default_rng(1)
    direction = rng.normal(size=positions.shape)
    weights = rng.normal(size=(op.shape[0], 3))

    def loss(x):
        return jnp.sum(weights * op(x) ** 2)

    _, tangent = jax.jvp(op, (positions,), (direction,))
    np.testing.assert_allclose(np.asarray(tangent), op.as_dense() @ direction, atol=1e-12)
    eps = 1e-6
    numeric = (loss(positions + eps * direction) - loss(positions - eps * direction)) / (2 * eps)
    analytic = jnp.vdot(jax.grad(loss)(positions), direction)
    np.testing.assert_allclose(float(analytic), float(numeric), rtol=1e-6)


def test_jit_vmap_and_batch_dims(spot):
    _, positions, op = spot
    rng = np.random.default_rng(2)
    batch = jnp.asarray(positions[None] + rng.normal(scale=0.01, size=(4, 188, 3)), jnp.float32)
    looped = np.stack([np.asarray(op(b)) for b in batch])
    np.testing.assert_allclose(np.asarray(jax.vmap(op)(batch)), looped, atol=1e-6)
    np.testing.assert_allclose(np.asarray(jax.jit(lambda o, b: o(b))(op, batch)), looped, atol=1e-6)  # batch dims
    np.testing.assert_allclose(np.asarray(eqx.filter_jit(op)(batch)), looped, atol=1e-6)
    # vmap over a non-leading axis, and over the feature axis of a (n, d) input
    swapped = jnp.moveaxis(batch, 0, 2)  # (188, 3, 4)
    out = jax.vmap(op, in_axes=2, out_axes=2)(swapped)
    np.testing.assert_allclose(np.moveaxis(np.asarray(out), 2, 0), looped, atol=1e-6)
    scalar_field = jnp.asarray(positions[:, 0], jnp.float32)
    np.testing.assert_allclose(np.asarray(op(scalar_field)), op.as_dense() @ positions[:, 0], atol=1e-5)


def test_jacfwd_jacrev_and_linear_transpose(x64):
    mesh, positions = shape("cube")
    op = ccjax.subdivision_operator(mesh, levels=1)
    dense = op.as_dense()
    f = lambda x: op(x)[:, 0]  # noqa: E731
    x = jnp.asarray(positions)
    expected = np.einsum("ij,k->ijk", dense, np.array([1.0, 0, 0]))
    np.testing.assert_allclose(np.asarray(jax.jacfwd(f)(x)), expected, atol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.jacrev(f)(x)), expected, atol=1e-12)
    transpose = jax.linear_transpose(op, x)
    ct = jnp.ones((op.shape[0], 3))
    np.testing.assert_allclose(np.asarray(transpose(ct)[0]), dense.T @ np.ones((op.shape[0], 3)), atol=1e-12)
    # second order: the Hessian of a quadratic is 2 A^T A
    hess = jax.hessian(lambda x: jnp.sum(op(x[:, None])[:, 0] ** 2))(x[:, 0])
    np.testing.assert_allclose(np.asarray(hess), 2 * dense.T @ dense, atol=1e-10)


def test_operator_inside_optimistix_least_squares():
    mesh, positions = shape("bob")
    op = ccjax.subdivision_operator(mesh, levels=1)
    target = op(jnp.asarray(positions, jnp.float32))
    start = jnp.asarray(positions * 0.9 + 0.01, jnp.float32)

    def residuals(x, args):
        return args(x) - target

    for solver in [optx.LevenbergMarquardt(rtol=1e-5, atol=1e-6), optx.GaussNewton(rtol=1e-5, atol=1e-6)]:
        solution = optx.least_squares(residuals, solver, start, args=op, max_steps=50, throw=False)
        np.testing.assert_allclose(np.asarray(solution.value), positions, atol=2e-4)


def test_operator_is_a_pytree_of_arrays_with_static_sizes(spot):
    _, positions, op = spot
    leaves = jax.tree_util.tree_leaves(op)
    assert leaves and all(isinstance(leaf, jax.Array) for leaf in leaves)
    traces = []

    @jax.jit
    def apply(o, x):
        traces.append(1)
        return o(x)

    x = jnp.asarray(positions, jnp.float32)
    apply(op, x)
    apply(op, x + 1)
    assert len(traces) == 1
    # the tables are arguments of the compiled function, not constants folded into it
    text = jax.jit(lambda o, x: o(x)).lower(op, x).as_text()
    sizes = [np.prod([int(d) for d in dims.split("x")[:-1]] or [1]) for dims in re.findall(r"constant dense<[^>]*> : tensor<([^>]*)>", text)]
    assert max(sizes, default=1) <= 16, "large constants were folded into the compiled function"


def test_level_zero_is_the_identity():
    mesh, positions = shape("cube")
    op = ccjax.subdivision_operator(mesh, levels=0)
    assert op.levels == 0 and op.shape == (mesh.n_vertices, mesh.n_vertices)
    np.testing.assert_allclose(np.asarray(op(jnp.asarray(positions, jnp.float32))), positions, atol=1e-6)


def test_bad_inputs_are_named(spot):
    mesh, positions, op = spot
    with pytest.raises(ccjax.InputError, match=r"expects 188 vertices .* shape \(100, 3\)"):
        op(jnp.zeros((100, 3)))
    with pytest.raises(ccjax.InputError, match="floating point"):
        op(jnp.zeros((188, 3), jnp.int32))
    with pytest.raises(ValueError, match="levels must be a non-negative integer"):
        ccjax.subdivision_operator(mesh, levels=-1)
    bad = positions.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ccjax.InputError, match="NaN or Inf at 1 vertex/vertices: 7"):
        ccjax.subdivide(mesh, bad, 1)
    with pytest.raises(ccjax.InputError, match=r"shape \(n_vertices, d\) = \(188, d\)"):
        ccjax.subdivide(mesh, positions[:10], 1)


def test_levels_must_be_integers_that_fit_int32_tables():
    mesh, positions = shape("cube")
    for levels in (True, 2.0, "1", None, -1):
        with pytest.raises(ccjax.InputError, match="levels must be a non-negative integer"):
            ccjax.hierarchy(mesh, levels)
        with pytest.raises(ccjax.InputError, match="levels must be a non-negative integer"):
            ccjax.subdivide(mesh, positions, levels)
    with pytest.raises(ccjax.InputError, match="levels=14 is too deep for this mesh"):
        ccjax.subdivide(mesh, positions, 14)  # 24 * 4^14 corners: was minutes of work, then a MemoryError
    with pytest.raises(ccjax.InputError, match="levels=14 is too deep"):
        ccjax.subdivision_operator(mesh, 14)
    with pytest.raises(ccjax.InputError, match="refine takes a ccjax.Mesh"):
        ccjax.refine([[0, 1, 2]])
    with pytest.raises(ccjax.InputError, match="disagrees"):
        ccjax.subdivision_operator(ccjax.hierarchy(mesh, 1), 2)


def test_positions_that_are_not_real_numbers_are_input_errors():
    mesh, positions = shape("cube")
    for bad in (positions + 1j, [[0.0, 1.0]] * 7 + [[0.0]], positions.astype(str), None):
        with pytest.raises(ccjax.InputError, match="positions must be a"):
            ccjax.subdivide(mesh, bad, 1)  # complex was a ComplexWarning, ragged a bare ValueError
