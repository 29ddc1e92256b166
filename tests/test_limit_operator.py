"""Limit stencils at refined vertices (`limit_operator`): convergence of refinement, agreement with exact
evaluation and with OpenSubdiv's limit positions (Blender fixtures), pytree behaviour and one compilation
for equal topologies."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import FIXTURES, diagonal, shape, torus
from scipy.spatial import cKDTree

import ccjax
from ccjax import LimitEvaluator
from ccjax._ptex import PtexCharts

def test_limit_positions_match_deep_subdivision(x64):
    """Refining further converges to the limit positions (geometrically, at rate lambda^k)."""
    mesh, x = shape("spot")
    lim = np.asarray(ccjax.limit_operator(mesh, levels=1).positions(jnp.asarray(x, jnp.float64)))
    errors = []
    for extra in (2, 4, 6):
        _, refined = ccjax.subdivide(mesh, x, 1 + extra)
        errors.append(np.abs(refined[: len(lim)] - lim).max() / diagonal(x))
    assert errors[2] < 0.25 * errors[1] < 0.25**2 * errors[0]
    assert errors[2] < 2e-3


def test_regular_masks_are_bspline_values_and_derivatives(x64):
    """On a regular torus the masks equal the bicubic B-spline at the knots (value, d/ds, d/dt)."""
    faces, x = torus(6, 8)
    mesh = ccjax.Mesh(faces)
    lim = ccjax.limit_operator(mesh, levels=0)
    ev = LimitEvaluator(mesh)
    # Each vertex's first corner is the origin of the frame the tangents refer to.
    first = mesh.vertex_corners[mesh.vertex_corner_offsets[:-1]]
    face, local = mesh.corner_face[first], mesh.corner_local[first]
    corner_uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)[local]
    p, du, dv = ev.evaluate(jnp.asarray(x), face, corner_uv[:, 0], corner_uv[:, 1], derivatives=1)
    # Chart directions of the corner's outgoing (s) and incoming (t) edges.
    s_dir = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])[local]
    t_dir = np.array([[0, 1], [-1, 0], [0, -1], [1, 0]])[local]
    ds = s_dir[:, :1] * du + s_dir[:, 1:] * dv
    dt = t_dir[:, :1] * du + t_dir[:, 1:] * dv
    t1, t2 = lim.tangents(jnp.asarray(x))
    np.testing.assert_allclose(lim.positions(jnp.asarray(x)), p, atol=1e-12)
    np.testing.assert_allclose(t1, ds, atol=1e-12)
    np.testing.assert_allclose(t2, dt, atol=1e-12)


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) for n in ["cube", "pole8", "tent", "xord_interior", "spot"]]
                         + ["xord_boundary"])
def test_normals_match_exact_evaluation(name, x64):
    """Limit normals at every level-2 vertex (extraordinary ones included) equal the evaluator's.

    Exceptions: at smooth boundary vertices with 3 or more faces the cross-boundary tangent mask (Biermann
    et al.'s, as OpenSubdiv) is not an eigenvector of Catmull-Clark's boundary rules, so the mask normal is
    only close to the exact one; at a boundary vertex with one face under "edge_only" the cross mode is a
    double eigenvalue 1/4, so the normal converges slowly (and depends on the direction of approach)."""
    mesh, x = shape(name)
    x = jnp.asarray(x)
    lim = ccjax.limit_operator(mesh, levels=2)
    vertex, chart, u, v = PtexCharts(mesh).vertex_charts(2)
    normals = np.asarray(LimitEvaluator(mesh).normals(x, chart, u, v))
    expected = np.asarray(lim.normals(x))[vertex]
    np.testing.assert_allclose(np.linalg.norm(expected, axis=1), 1.0, atol=1e-12)
    assert (np.sum(normals * expected, axis=1) > 0).all()
    sine = np.linalg.norm(np.cross(normals, expected), axis=1)
    fine = ccjax.hierarchy(mesh, 2).mesh
    faces = fine.vertex_n_faces[vertex]
    biermann = fine.is_boundary_vertex[vertex] & ((faces >= 3) | ((faces == 1) & (mesh.boundary == "edge_only")))
    assert sine[~biermann].max() < 1e-6
    if biermann.any():
        print(f"{name}: mask normals at irregular boundary vertices differ by up to {sine[biermann].max():.3g} rad")
        assert sine[biermann].max() < 0.1


def test_limit_operator_is_a_jittable_pytree():
    mesh, x = shape("cube")
    lim = ccjax.limit_operator(mesh, levels=2)
    eager = lim.positions(jnp.asarray(x, jnp.float32))
    jitted = jax.jit(lambda op, p: op.positions(p))(lim, jnp.asarray(x, jnp.float32))
    np.testing.assert_allclose(eager, jitted, atol=1e-6)
    assert eager.shape == (lim.shape[0], 3) == (98, 3) and lim.shape == (98, 8)
    grad = jax.grad(lambda p: jnp.sum(lim.normals(p)[:, 2]))(jnp.asarray(x, jnp.float32))
    assert grad.shape == x.shape and bool(jnp.isfinite(grad).all())
    # vmap over several control point sets
    batch = jax.vmap(lim.positions)(jnp.stack([jnp.asarray(x, jnp.float32)] * 2))
    np.testing.assert_allclose(batch[1], eager, atol=1e-6)


def test_isolated_vertices():
    mesh = ccjax.Mesh([[0, 1, 2, 3]], n_vertices=5)
    x = np.random.default_rng(0).normal(size=(5, 3))
    lim = ccjax.limit_operator(mesh, 0)
    np.testing.assert_allclose(lim.positions(jnp.asarray(x, jnp.float32))[4], x[4], rtol=1e-6)
    assert float(jnp.abs(lim.normals(jnp.asarray(x, jnp.float32))[4]).max()) == 0.0


def test_equal_meshes_share_one_compilation():
    """Operators of two separately built, equal meshes have one pytree structure: one compilation serves both."""
    (first, x), (second, _) = shape("cube"), shape("cube")
    assert first is not second
    ops = [ccjax.limit_operator(m, 1) for m in (first, second)]
    assert jax.tree.structure(ops[0]) == jax.tree.structure(ops[1])
    normals = jax.jit(lambda op, p: op.normals(p))
    p = jnp.asarray(x, jnp.float32)
    out = [normals(op, p) for op in ops]
    np.testing.assert_array_equal(out[0], out[1])
    assert normals._cache_size() == 1
    normals(ccjax.limit_operator(first, 2), p)  # another level is another operator: the counter counts
    assert normals._cache_size() == 2


# ------------------------------------------------------------------------------ OpenSubdiv fixtures


BIG_FIXTURES = {"bishop", "car", "pawn", "rook"}  # thousands of semi-sharp crease edges: slow to build


def _limit_fixtures():
    index = json.loads((FIXTURES / "index.json").read_text())
    return [pytest.param(f, marks=pytest.mark.slow) if f["shape"] in BIG_FIXTURES else f
            for f in index["fixtures"] if f["limit"]]


def _darts(mesh) -> np.ndarray:
    """Vertices with exactly one sharp incident edge and no sharpness of their own (darts)."""
    sharp = mesh.edges[mesh.edge_sharpness > 0].reshape(-1)
    count = np.bincount(sharp, minlength=mesh.n_vertices)
    return (count == 1) & (mesh.vertex_sharpness == 0)


@pytest.mark.parametrize("fixture", _limit_fixtures(), ids=lambda f: f["file"])
def test_limit_positions_against_opensubdiv(fixture, x64):
    """Blender/OpenSubdiv limit positions of the level-2 vertices (a float32 point set), smooth and creased
    shapes (their own semi-sharp and infinitely sharp creases and corners).

    They agree to 1e-6 of the diagonal everywhere, near extraordinary vertices too: OpenSubdiv's patches
    (Gregory end caps near extraordinary vertices) approximate the surface between vertices but interpolate
    the exact limit points at their corners, which are what `use_limit_surface` writes for the vertices.
    Except at darts (one sharp edge), where OpenSubdiv isolates the dart and applies the smooth limit mask at
    its isolation level, which is not the dart's limit (ours are the eigenvector limits, checked against
    refinement in `test_masks`): there they differ by up to ~1e-5 of the diagonal."""
    data = np.load(FIXTURES / fixture["file"])
    mesh, x = shape(fixture["shape"], boundary=fixture["boundary"])
    if not fixture["creases_applied"]:
        mesh = mesh.with_tags(edge_sharpness=None, vertex_sharpness=None)
    level = int(fixture["level"])
    ours = np.asarray(ccjax.limit_operator(mesh, levels=level).positions(jnp.asarray(x)))
    theirs = data["points"]
    assert int(data["n_points"]) == len(ours)
    distance, nearest = cKDTree(ours).query(theirs)
    distance /= diagonal(x)
    dart = _darts(ccjax.hierarchy(mesh, level).mesh)[nearest]
    print(f"{fixture['file']}: max distance {distance.max():.3g} of the bbox diagonal, {dart.sum()} darts")
    # Blender works in float32: at least 4 ulps of the largest coordinate (the rook sits far from the origin).
    tolerance = max(1e-6, 4 * np.finfo(np.float32).eps * np.abs(x).max() / diagonal(x))
    assert distance[~dart].max(initial=0.0) < tolerance
    assert distance[dart].max(initial=0.0) < 2e-5
