"""Property-based checks over generated meshes (hypothesis)."""

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

import ccjax
import ccjax._topology.mesh
from ccjax import Mesh
from helpers import grid
from meshgen import any_mesh, chart_seam_points, examples, tagged


@st.composite
def polygon_meshes(draw):
    """Grids (open, cylinder or torus) whose quads are randomly split into triangles or merged into hexagons."""
    n, m = draw(st.integers(2, 6)), draw(st.integers(2, 6))
    wrap_u, wrap_v = draw(st.booleans()), draw(st.booleans())
    n, m = max(n, 3 if wrap_u else 1), max(m, 3 if wrap_v else 1)
    faces, positions = grid(n, m, wrap_u=wrap_u, wrap_v=wrap_v)
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    kind = rng.integers(0, 3, size=len(faces))  # 0: quad, 1: two triangles, 2: merge with the next quad in v
    out, used = [], np.zeros(len(faces), bool)
    for f, quad in enumerate(faces):  # tiny generated meshes: a loop here is test-data construction only
        if used[f]:
            continue
        j = f % m
        if kind[f] == 2 and j + 1 < m and not used[f + 1]:
            nxt = faces[f + 1]
            out.append([quad[0], quad[1], nxt[1], nxt[2], nxt[3], quad[3]])
            used[f + 1] = True
        elif kind[f] == 1:
            out += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
        else:
            out.append(list(quad))
        used[f] = True
    positions = positions + rng.normal(scale=0.2, size=positions.shape)
    boundary = draw(st.sampled_from(["edge_only", "edge_and_corner"]))
    return Mesh(out, len(positions), boundary=boundary), positions


def euler_characteristic(mesh: Mesh) -> int:
    return mesh.n_vertices - mesh.n_edges + mesh.n_faces


@settings(max_examples=40, deadline=None)
@given(polygon_meshes())
def test_refinement_invariants_on_random_polygon_meshes(case):
    mesh, positions = case
    child, stencils = ccjax.refine(mesh)
    np.testing.assert_allclose(stencils.sum(axis=1), 1.0, atol=1e-12)
    assert child.n_vertices == mesh.n_vertices + mesh.n_faces + mesh.n_edges
    assert euler_characteristic(child) == euler_characteristic(mesh)
    assert np.count_nonzero(child.is_boundary_edge) == 2 * np.count_nonzero(mesh.is_boundary_edge)
    # Affine invariance: refining transformed points equals transforming refined points.
    rng = np.random.default_rng(0)
    matrix, shift = rng.normal(size=(3, 3)), rng.normal(size=3)
    np.testing.assert_allclose(stencils @ (positions @ matrix + shift), (stencils @ positions) @ matrix + shift,
                               atol=1e-10)


@settings(max_examples=8, deadline=None)
@given(polygon_meshes(), st.integers(1, 2))
def test_operator_equals_scipy_on_random_meshes(case, levels):
    mesh, positions = case
    op = ccjax.subdivision_operator(mesh, levels=levels)
    _, expected = ccjax.subdivide(mesh, positions, levels)
    np.testing.assert_allclose(np.asarray(op(positions.astype(np.float32))), expected, atol=1e-4)
    np.testing.assert_allclose(op.to_scipy().toarray(), op.T.to_scipy().toarray().T, atol=1e-7)


# ---------------------------------------------------------------------------- generated families (meshgen)
#
# Fans, strips, n-gons and prisms, quad-dominant grids with boundaries, removed faces and holes, each with random
# creases, corners and options. `HYPOTHESIS_PROFILE=slow` runs ten times as many examples.


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q * np.array([1.0, 1.0, np.linalg.det(q)])  # a rotation, not a reflection


@settings(max_examples=examples(30))
@given(tagged(any_mesh()))
def test_generated_meshes_refine_to_valid_meshes_with_rows_summing_to_one(case):
    mesh, positions = case
    h = ccjax.hierarchy(mesh, 2)
    points = positions
    for level, matrix in enumerate(h.matrices):
        np.testing.assert_allclose(matrix.sum(axis=1), 1.0, atol=1e-12)
        assert np.isfinite(matrix.data).all()
        points = matrix @ points
        assert np.isfinite(points).all()
        child = h.meshes[level + 1]
        assert (child.face_sizes == 4).all() and np.isfinite(child.edge_sharpness).all()
        Mesh(child.faces_list(), child.n_vertices)  # the child passes the topology checks


@settings(max_examples=examples(20))
@given(tagged(any_mesh()), st.integers(0, 2**16))
def test_refinement_is_translation_and_rotation_equivariant(case, seed):
    mesh, positions = case
    rotation, shift = _rotation(seed), np.random.default_rng(seed).normal(size=3) * 10
    _, refined = ccjax.subdivide(mesh, positions, 2)
    _, moved = ccjax.subdivide(mesh, positions @ rotation.T + shift, 2)
    np.testing.assert_allclose(moved, refined @ rotation.T + shift, atol=1e-12 * (1 + np.abs(moved).max()))


@settings(max_examples=examples(20))
@given(tagged(any_mesh()))
def test_refining_the_refined_mesh_equals_two_level_refinement(case):
    mesh, _ = case
    child, first = ccjax.refine(mesh)
    grandchild, second = ccjax.refine(child)
    h = ccjax.hierarchy(mesh, 2)
    assert grandchild == h.meshes[2]
    np.testing.assert_allclose((second @ first).toarray(), h.composite().toarray(), atol=1e-14)
    # The child's relations were derived from its parent: a validated copy with the same tags refines the same.
    copy = Mesh(child.faces_list(), child.n_vertices, edge_sharpness=child.edge_sharpness,
                vertex_sharpness=child.vertex_sharpness, holes=child.holes, boundary=child.boundary,
                crease_method=child.crease_method, triangle_rule=child.triangle_rule)
    again, second_again = ccjax.refine(copy)
    assert again == grandchild
    np.testing.assert_allclose(second_again.toarray(), second.toarray(), atol=1e-15)


@settings(max_examples=examples(4))
@given(tagged(any_mesh()), st.integers(0, 2**16))
def test_reverse_mode_table_is_the_transpose(case, seed):
    import jax

    mesh, positions = case
    with jax.enable_x64(True):
        op = ccjax.subdivision_operator(mesh, 2)
        a = op.to_scipy()
        cotangent = np.random.default_rng(seed).normal(size=(op.shape[0], 3))
        _, pullback = jax.vjp(op, positions)
        np.testing.assert_allclose(np.asarray(pullback(cotangent)[0]), a.T @ cotangent, atol=1e-12)
        np.testing.assert_allclose(op.T.to_scipy().toarray(), a.T.toarray(), atol=1e-14)
        _, tangent = jax.jvp(op, (positions,), (positions,))
        np.testing.assert_allclose(np.asarray(tangent), a @ positions, atol=1e-12)


@pytest.mark.slow  # ~14 s; test_evaluator checks seam continuity on fixed cages in the default run
@settings(max_examples=examples(3))
@given(any_mesh(), st.integers(0, 2**16))
def test_exact_evaluation_is_continuous_across_chart_seams_and_equivariant(case, seed):
    import jax

    mesh, positions = case
    chart, u, v, key = chart_seam_points(mesh)
    face = mesh.ptex_faces()[0][chart]
    surface = ~ccjax._topology.mesh.effective_holes(mesh)[face]
    chart, u, v, key = chart[surface], u[surface], v[surface], key[surface]
    with jax.enable_x64(True):
        ev = ccjax.LimitEvaluator(mesh)  # every cage refine accepts (valence 2, creases, holes, ...)
        result = ev.evaluate(positions, chart, u, v, derivatives=2)
        for value in result:
            assert np.isfinite(np.asarray(value)).all()
        position = np.asarray(result.position)
        normal = np.asarray(ev.normals(positions, chart, u, v))
        # Every point shared by two charts has one position and one normal.
        order = np.argsort(key, kind="stable")
        pairs = np.flatnonzero(np.diff(key[order]) == 0)
        first, second = order[pairs], order[pairs + 1]
        assert len(pairs) or not (mesh.edge_n_faces == 2).any()  # every interior edge gives shared points
        event(f"{len(pairs)} shared seam points")
        scale = float(np.linalg.norm(np.ptp(positions, axis=0)))
        np.testing.assert_allclose(position[first], position[second], atol=1e-11 * scale)
        np.testing.assert_allclose(normal[first], normal[second], atol=1e-7)
        rotation, shift = _rotation(seed), np.random.default_rng(seed).normal(size=3)
        moved = ev.evaluate(positions @ rotation.T + shift, chart, u, v, derivatives=1)
        np.testing.assert_allclose(np.asarray(moved.position), position @ rotation.T + shift, atol=1e-11 * scale)
        np.testing.assert_allclose(np.asarray(moved.du), np.asarray(result.du) @ rotation.T, atol=1e-10 * scale)
        np.testing.assert_allclose(np.asarray(ev.normals(positions @ rotation.T + shift, chart, u, v)),
                                   normal @ rotation.T, atol=1e-9)
