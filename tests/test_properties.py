"""Property-based checks over generated meshes (hypothesis)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import ccjax
from ccjax import Mesh
from helpers import grid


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
