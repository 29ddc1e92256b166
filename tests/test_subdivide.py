"""`Subdivide`: equal to the operator and the host refinement, under every transformation, inside models,
with optax, serialised; batching, dtypes, no host callbacks, errors.

The sharpness path is tested on the same small cage (`chaikin2`, 2 levels) as `test_sharpness.py`, so the
compiled functions are shared.
"""

import io

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import shape

import ccjax


@pytest.fixture(scope="module")
def spot():
    mesh, positions = shape("spot")
    return mesh, jnp.asarray(positions, jnp.float32), ccjax.Subdivide(mesh, levels=2, sharpness=False)


@pytest.fixture(scope="module")
def creased():
    with jax.enable_x64(True):
        mesh, positions = shape("chaikin2")
        return mesh, jnp.asarray(positions), ccjax.Subdivide(mesh, levels=2)


def test_matches_the_operator_and_the_host_refinement(spot):
    mesh, x, sub = spot
    fine_mesh, expected = ccjax.subdivide(mesh, np.asarray(x, np.float64), 2)
    np.testing.assert_allclose(np.asarray(sub(x)), expected, atol=1e-5)
    assert sub(x).dtype == jnp.float32 and (sub.n_vertices, sub.n_fine, sub.levels) == (188, 2930, 2)
    np.testing.assert_array_equal(np.asarray(sub.faces), fine_mesh.face_verts.reshape(-1, 4))
    assert sub.faces.dtype == jnp.int32 and sub.sharpness is None


def test_faces_drop_holes_and_triangulate_mixed_cages():
    mesh, _ = shape("hole_test1")
    sub = ccjax.Subdivide(mesh, levels=1, sharpness=False)
    fine = ccjax.hierarchy(mesh, 1).mesh
    assert fine.holes.any() and len(sub.faces) == int((~fine.holes).sum())
    mixed, _ = shape("spot")  # triangles, quads and pentagons
    assert ccjax.Subdivide(mixed, levels=0, sharpness=False).faces.shape == (len(mixed.triangles()), 3)


def test_batches_broadcast_and_one_dimensional_input(creased, x64):
    mesh, x, sub = creased
    rng = np.random.default_rng(0)
    xs = jnp.stack([x, 2.0 * x + 1.0])
    s = jnp.asarray(rng.uniform(0, 3, (3, 1, mesh.n_edges)))  # broadcasts with the batch of 2 cages
    out = sub(xs, edge_sharpness=s)
    assert out.shape == (3, 2, sub.n_fine, 3)
    np.testing.assert_allclose(np.asarray(out[1, 1]), np.asarray(sub(xs[1], edge_sharpness=s[1, 0])), atol=1e-12)
    # the mesh's own tags through the sharpness path give the operator's points, batched or 1-D
    tags = jnp.asarray(mesh.edge_sharpness)
    np.testing.assert_allclose(np.asarray(sub(xs, edge_sharpness=tags)), np.asarray(sub(xs)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(sub(xs[1])), np.asarray(sub(xs)[1]), atol=1e-12)
    np.testing.assert_allclose(np.asarray(sub(x[:, 0])), np.asarray(sub(x))[:, 0], atol=1e-12)


def test_default_path_under_every_transformation():
    mesh, positions = shape("cube")
    sub = ccjax.Subdivide(mesh, levels=1, sharpness=False)
    x = jnp.asarray(positions, jnp.float32)
    dense = jnp.asarray(sub.operator.as_dense(), jnp.float32)
    w = jnp.asarray(np.random.default_rng(1).normal(size=(sub.n_fine, 3)), jnp.float32)

    def loss(x, layer):
        return jnp.sum(w * layer(x))

    expected = dense @ x
    np.testing.assert_allclose(np.asarray(eqx.filter_jit(lambda l, x: l(x))(sub, x)), expected, atol=2e-5)
    np.testing.assert_allclose(np.asarray(jax.grad(loss)(x, sub)), dense.T @ w, atol=2e-4)
    np.testing.assert_allclose(np.asarray(jax.grad(jax.checkpoint(loss))(x, sub)), dense.T @ w, atol=2e-4)
    xs = jnp.stack([x, x + 1.0])
    np.testing.assert_allclose(np.asarray(jax.vmap(sub)(xs)), np.asarray(sub(xs)), atol=1e-5)
    _, scanned = jax.lax.scan(lambda carry, x: (carry, sub(x)), 0.0, xs)
    np.testing.assert_allclose(np.asarray(scanned), np.asarray(sub(xs)), atol=1e-5)
    first = lambda x: sub(x)[:4]  # noqa: E731
    jac_fwd, jac_rev = jax.jacfwd(first)(x), jax.jacrev(first)(x)  # (4, 3, 8, 3)
    np.testing.assert_allclose(np.asarray(jac_fwd), np.asarray(jac_rev), atol=1e-6)
    np.testing.assert_allclose(np.asarray(jac_fwd[:, 0, :, 0]), np.asarray(dense[:4]), atol=1e-6)


def _sharp_case(creased):
    mesh, x, sub = creased
    rng = np.random.default_rng(2)
    s = jnp.asarray(rng.uniform(0.2, 0.8, mesh.n_edges) + rng.integers(0, 2, mesh.n_edges))
    w = jnp.asarray(rng.normal(size=(sub.n_fine, 3)))

    def loss(s, x, layer):
        return jnp.sum(w * layer(x, edge_sharpness=s))

    return mesh, x, sub, s, w, loss


def test_sharpness_path_under_jit_and_vmap(creased, x64):
    """(`grad`, `jvp`: `test_sharpness.py`; the rest: the slow test below.)"""
    mesh, x, sub, s, w, loss = _sharp_case(creased)
    plain = sub(x, edge_sharpness=s)
    np.testing.assert_allclose(np.asarray(eqx.filter_jit(lambda l, x, s: l(x, edge_sharpness=s))(sub, x, s)),
                               np.asarray(plain), atol=1e-12)
    batch = jnp.stack([s, s + 0.5])
    mapped = jax.vmap(lambda s: sub(x, edge_sharpness=s))(batch)
    np.testing.assert_allclose(np.asarray(mapped[1]), np.asarray(sub(x, edge_sharpness=batch[1])), atol=1e-12)


@pytest.mark.slow
def test_sharpness_path_under_jacobians_scan_and_checkpoint(creased, x64):
    mesh, x, sub, s, w, loss = _sharp_case(creased)
    grad = jax.grad(loss)(s, x, sub)
    np.testing.assert_allclose(np.asarray(jax.grad(jax.checkpoint(loss))(s, x, sub)), np.asarray(grad), atol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.jacfwd(lambda s: loss(s, x, sub))(s)), np.asarray(grad), atol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.jacrev(lambda s: loss(s, x, sub))(s)), np.asarray(grad), atol=1e-12)
    batch = jnp.stack([s, s + 0.5])
    _, scanned = jax.lax.scan(lambda c, s: (c, sub(x, edge_sharpness=s)), 0.0, batch)
    np.testing.assert_allclose(np.asarray(scanned), np.asarray(sub(x, edge_sharpness=batch)), atol=1e-12)
    # gradients with respect to the control points are the operator's for the mesh's own tags
    tags = jnp.asarray(mesh.edge_sharpness)
    g_sharp = jax.grad(lambda x: jnp.sum(w * sub(x, edge_sharpness=tags)))(x)
    np.testing.assert_allclose(np.asarray(g_sharp), np.asarray(jax.grad(lambda x: jnp.sum(w * sub(x)))(x)),
                               atol=1e-12)


class _Deformer(eqx.Module):
    """A model holding a `Subdivide` layer: a learnable offset of the cage, refined."""

    offset: jax.Array
    subdivide: ccjax.Subdivide

    def __call__(self, x):
        return self.subdivide(x + self.offset)


def test_inside_an_equinox_model_with_optax_and_serialised(tmp_path):
    optax = pytest.importorskip("optax")
    mesh, positions = shape("cube")
    sub = ccjax.Subdivide(mesh, levels=1, sharpness=False)
    x = jnp.asarray(positions, jnp.float32)
    model = _Deformer(jnp.zeros_like(x), sub)
    target = sub(x + jnp.asarray([[0.1, -0.2, 0.05]], jnp.float32))
    optimiser = optax.adam(1e-2)
    params = eqx.filter(model, eqx.is_inexact_array)
    state = optimiser.init(params)

    @eqx.filter_jit
    def step(model, state):
        loss, grads = eqx.filter_value_and_grad(lambda m: jnp.mean((m(x) - target) ** 2))(model)
        updates, state = optimiser.update(grads, state, eqx.filter(model, eqx.is_inexact_array))
        return eqx.apply_updates(model, updates), state, loss

    losses = []
    for _ in range(30):
        model, state, loss = step(model, state)
        losses.append(float(loss))
    assert losses[-1] < 0.1 * losses[0]
    # the layer's tables got zero gradients: Adam left them as they were
    for before, after in zip(jax.tree.leaves(sub), jax.tree.leaves(model.subdivide)):
        np.testing.assert_array_equal(np.asarray(before), np.asarray(after))
    # serialised and read back into a freshly built model of the same topology
    path = tmp_path / "model.eqx"
    eqx.tree_serialise_leaves(path, model)
    blank = _Deformer(jnp.zeros_like(x), ccjax.Subdivide(mesh, levels=1, sharpness=False))
    loaded = eqx.tree_deserialise_leaves(path, blank)
    assert eqx.tree_equal(loaded, model) and float(jnp.abs(loaded.offset).max()) > 0
    buffer = io.BytesIO()
    creased = ccjax.Subdivide(shape("chaikin2")[0], levels=2)
    eqx.tree_serialise_leaves(buffer, creased)
    buffer.seek(0)
    assert eqx.tree_equal(eqx.tree_deserialise_leaves(buffer, creased), creased)


def test_equal_topologies_share_one_compiled_function(creased, x64):
    mesh, x, sub = creased
    traces = []

    @eqx.filter_jit
    def apply(layer, x, s):
        traces.append(1)
        return layer(x, edge_sharpness=s)

    s = jnp.ones(mesh.n_edges)
    apply(sub, x, s)
    again = ccjax.Subdivide(shape("chaikin2")[0], levels=2)  # an equal mesh, loaded again
    apply(again, 2.0 * x, s)
    assert len(traces) == 1


def test_dtype_follows_the_input_and_no_host_callbacks(creased, x64):
    mesh, x, sub = creased  # float64 tables
    x32, s32, s64 = x.astype(jnp.float32), jnp.ones(mesh.n_edges, jnp.float32), jnp.ones(mesh.n_edges)
    dtype = lambda fn, *args: jax.eval_shape(fn, *args).dtype  # noqa: E731
    assert dtype(sub, x32) == jnp.float32
    assert dtype(lambda x, s: sub(x, edge_sharpness=s), x32, s64) == jnp.float32
    assert dtype(lambda x, s: sub(x, edge_sharpness=s), x, s32) == jnp.float64
    assert dtype(jax.grad(lambda s: jnp.sum(sub(x32, edge_sharpness=s))), s32) == jnp.float32
    for fn in (lambda x, s: sub(x), lambda x, s: sub(x, edge_sharpness=s),
               jax.grad(lambda x, s: jnp.sum(sub(x, edge_sharpness=s)), argnums=(0, 1))):
        text = str(jax.make_jaxpr(fn)(x, s64))
        assert "callback" not in text and "pure_callback" not in text


def test_bad_input_raises_input_errors(creased):
    mesh, x, sub = creased
    x = x.astype(jnp.float32)
    with pytest.raises(ccjax.InputError, match=r"\(\*batch, 20, d\)"):
        sub(x[:5])
    with pytest.raises(ccjax.InputError, match="floating"):
        sub(jnp.ones((20, 3), jnp.int32))
    with pytest.raises(ccjax.InputError, match="edge_sharpness must have shape"):
        sub(x, edge_sharpness=jnp.ones(3))
    bad = np.ones(mesh.n_edges)
    bad[[4, 7]] = [-1.0, np.nan]
    with pytest.raises(ccjax.InputError, match=r"finite and >= 0.*4: -1\.0.*7: nan"):
        sub(x, edge_sharpness=bad)
    with pytest.raises(ccjax.InputError, match="vertex_sharpness"):
        sub(x, vertex_sharpness=np.full(mesh.n_vertices, np.inf))
    with pytest.raises(ccjax.InputError, match="sharpness=False"):
        ccjax.Subdivide(mesh, levels=1, sharpness=False)(x, edge_sharpness=np.ones(mesh.n_edges))
    with pytest.raises(TypeError, match="ccjax.Mesh"):
        ccjax.Subdivide(np.zeros((3, 4)), levels=1)
    with pytest.raises(ValueError, match="levels"):
        ccjax.Subdivide(mesh, levels=-1)
