"""`_operators.levels` and `_operators.tables`: the two-stage level tables and their transposes equal the plain
scipy stencil matrices, on random meshes with every kind of tag and every table layout."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ccjax
from ccjax._operators import tables
from ccjax._operators.levels import level_tables
from ccjax._refinement.refine import stencil_masks, stencils
from helpers import shape
from test_properties import polygon_meshes

SHARPNESS = [0.3, 0.5, 1.0, 1.2, 1.5, 2.0, 2.7, 10.0]

# Layouts: the defaults (small stages are one padded part), and runs of a few rows as parts of their own.
LAYOUTS = [dict(), dict(min_run=4, small_stage=0, max_runs=64)]
KERNEL_LAYOUTS = [dict(), dict(min_run=256, small_stage=0, max_runs=2)]  # fewer parts: less to compile


@st.composite
def tagged_meshes(draw):
    """`polygon_meshes` with random creases, corners, holes, boundary rule, crease method and triangle rule."""
    mesh, positions = draw(polygon_meshes())
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    edges = np.where(rng.random(mesh.n_edges) < 0.3, rng.choice(SHARPNESS, mesh.n_edges), 0.0)
    corners = np.where(rng.random(mesh.n_vertices) < 0.15, rng.choice(SHARPNESS, mesh.n_vertices), 0.0)
    holes = np.flatnonzero(rng.random(mesh.n_faces) < 0.1)
    mesh = mesh.with_tags(
        edge_sharpness=edges,
        vertex_sharpness=corners,
        holes=holes,
        boundary=draw(st.sampled_from(["edge_only", "edge_and_corner", "none"])),
        crease_method=draw(st.sampled_from(["uniform", "chaikin"])),
        triangle_rule=draw(st.sampled_from(["catmark", "smooth"])),
    )
    return mesh, positions


def _tables_as_scipy(mesh, layout):
    forward, transpose, _, _ = level_tables(mesh, stencil_masks(mesh), dtype=np.float64, **layout)
    return tables.table_to_scipy(forward[1], forward[0]), tables.table_to_scipy(transpose[1], transpose[0])


@settings(max_examples=30, deadline=None)
@given(tagged_meshes(), st.sampled_from(LAYOUTS))
def test_level_tables_equal_the_scipy_stencils_on_random_tagged_meshes(case, layout):
    mesh, _ = case
    for _ in range(2):
        expected = stencils(mesh)
        forward, transpose = _tables_as_scipy(mesh, layout)
        np.testing.assert_allclose(forward.toarray(), expected.toarray(), rtol=0, atol=1e-14)
        np.testing.assert_allclose(transpose.toarray(), expected.T.toarray(), rtol=0, atol=1e-14)
        mesh = ccjax.refine(mesh)[0]


def test_encode_weights_picks_the_smallest_exact_storage():
    uniform = np.tile(np.array([[0.5], [0.25], [0.25]]), (1, 100))
    assert tables.encode_weights(uniform, 100, np.float32)[0] == "uniform"
    coded = uniform.copy()
    coded[:, ::7] = [[1.0], [0.0], [0.0]]
    kind, (codes, lut) = tables.encode_weights(coded, 100, np.float64)
    assert kind == "coded" and codes.dtype == np.uint8
    np.testing.assert_array_equal(lut[:, codes], coded)
    full = np.random.default_rng(0).random((3, 100))
    assert tables.encode_weights(full, 100, np.float32)[0] == "full"
    # groups of slots sharing one value per row are checked without building (K, rows) weights
    assert tables.encode_weights([(1, np.full(9, 0.5)), (2, 0.25)], 9, np.float32)[0] == "uniform"
    for array in tables.encode_weights(coded, 100, np.float32)[1]:
        assert array.ctypes.data % 64 == 0 and not array.flags.writeable  # zero-copy device arrays


@pytest.mark.parametrize("layout", KERNEL_LAYOUTS)
def test_every_kernel_path_matches_scipy_with_its_transforms(layout, monkeypatch, x64):
    """Parts as unrolled gathers (`COMPACT_ENTRIES = 0`) and as single gathers, padded parts, copies, ranges
    and coded weights, under apply, jvp and vjp, on a creased cage with a boundary and triangles."""
    mesh, positions = shape("car")
    mesh = mesh.with_tags(vertex_sharpness=np.where(np.arange(mesh.n_vertices) % 17 == 0, 1.5, 0.0))
    rng = np.random.default_rng(0)
    for compact in (tables.COMPACT_ENTRIES, 0):
        monkeypatch.setattr(tables, "COMPACT_ENTRIES", compact)
        meshes = ccjax.hierarchy(mesh, 2).meshes
        built = [level_tables(m, stencil_masks(m), dtype=np.float64, **layout) for m in meshes[:2]]
        op = ccjax.StencilOperator.from_tables([b[0] for b in built], [b[1] for b in built][::-1], 0, 0)
        matrix = ccjax.hierarchy(mesh, 2).composite()
        kinds = {p.weights for t in op.layout.tables for s in t.stages for p in s.parts if hasattr(p, "weights")}
        assert {"uniform", "coded"} <= kinds
        x = rng.normal(size=(mesh.n_vertices, 3))
        np.testing.assert_allclose(np.asarray(op(x)), matrix @ x, atol=1e-12)
        dx, ct = rng.normal(size=x.shape), rng.normal(size=(matrix.shape[0], 3))
        _, tangent = jax.jvp(op, (jnp.asarray(x),), (jnp.asarray(dx),))
        np.testing.assert_allclose(np.asarray(tangent), matrix @ dx, atol=1e-12)
        (cotangent,) = jax.vjp(op, jnp.asarray(x))[1](jnp.asarray(ct))
        np.testing.assert_allclose(np.asarray(cotangent), matrix.T @ ct, atol=1e-12)
