"""The sharpness path (`_layers/sharpness.py`): equal to `ccjax.refine` with the same tags on every creased
OpenSubdiv shape, gradients equal finite differences away from integer sharpness, one-sided at zero."""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DATA, shape

import ccjax
from ccjax._layers.sharpness import SharpnessRefinement


def _creased_shapes():
    out = []
    for path in sorted(DATA.glob("catmark_*.obj")):
        lines = path.read_text().splitlines()
        if not any(line.startswith(("t crease", "t corner")) for line in lines):
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out.append((path.stem, *ccjax.load_obj(path)))
        except ccjax.TopologyError:
            pass
    return out


CREASED = _creased_shapes()


def _union(shapes, **options):
    """One mesh holding every `(name, mesh, positions)` as a component, the shapes' own tags carried over."""
    faces, positions, pairs, values, corners, corner_values, offset = [], [], [], [], [], [], 0
    for _, mesh, points in shapes:
        faces += [[v + offset for v in f] for f in mesh.faces_list()]
        positions.append(points)
        sharp = np.flatnonzero(mesh.edge_sharpness)
        pairs.append(mesh.edges[sharp] + offset)
        values.append(mesh.edge_sharpness[sharp])
        tagged = np.flatnonzero(mesh.vertex_sharpness)
        corners.append(tagged + offset)
        corner_values.append(mesh.vertex_sharpness[tagged])
        offset += mesh.n_vertices
    mesh = ccjax.Mesh(faces, offset, edge_sharpness=(np.concatenate(pairs), np.concatenate(values)),
                      vertex_sharpness=(np.concatenate(corners), np.concatenate(corner_values)), **options)
    return mesh, np.concatenate(positions)


def _groups():
    """The creased shapes grouped by their options, plus the triangle option on the shapes with triangles."""
    groups = {}
    for name, mesh, points in CREASED:
        key = (("boundary", mesh.boundary), ("crease_method", mesh.crease_method))
        groups.setdefault(key, []).append((name, mesh, points))
    out = [(dict(key), shapes) for key, shapes in sorted(groups.items())]
    triangles = [s for s in CREASED if (s[1].face_sizes == 3).any()]
    out.append(({"boundary": "edge_only", "crease_method": "uniform", "triangle_rule": "smooth"}, triangles))
    return out


GROUPS = _groups()


def test_every_creased_shape_is_in_a_group():
    names = {name for _, shapes in GROUPS for name, _, _ in shapes}
    assert names == {name for name, _, _ in CREASED} and len(names) >= 30
    assert {g["crease_method"] for g, _ in GROUPS} == {"uniform", "chaikin"}
    assert {g["boundary"] for g, _ in GROUPS} == {"edge_only", "edge_and_corner", "none"}


@eqx.filter_jit
def _refine(refinement, x, edges, vertices):
    return refinement(x, edges, vertices)


@pytest.mark.parametrize("group", range(len(GROUPS)), ids=["-".join(map(str, g.values())) for g, _ in GROUPS])
def test_matches_refine_with_the_same_tags(group, x64):
    options, shapes = GROUPS[group]
    mesh, positions = _union(shapes, **options)
    levels = 2
    refinement = SharpnessRefinement.build(ccjax.hierarchy(mesh, levels).meshes)
    rng = np.random.default_rng(group)
    tagged_edges, tagged_vertices = mesh.edge_sharpness > 0, mesh.vertex_sharpness > 0
    draws = [
        # the shapes' own tags
        (mesh.edge_sharpness, mesh.vertex_sharpness),
        # random semi-sharp and infinite values on the tagged elements
        (np.where(tagged_edges, rng.choice([0.3, 1.0, 1.7, 2.5, 10.0, 12.0], mesh.n_edges)
                  * rng.uniform(0.5, 1.0, mesh.n_edges), 0.0),
         np.where(tagged_vertices, rng.uniform(0.0, 3.0, mesh.n_vertices), 0.0)),
        # random sharpness everywhere, a fifth of it zero
        (rng.uniform(0.0, 3.5, mesh.n_edges) * (rng.random(mesh.n_edges) > 0.2),
         rng.uniform(0.0, 2.5, mesh.n_vertices) * (rng.random(mesh.n_vertices) > 0.8)),
    ]
    for edges, vertices in draws:
        tagged = mesh.with_tags(edge_sharpness=edges, vertex_sharpness=vertices)
        _, expected = ccjax.subdivide(tagged, positions, levels)
        got = _refine(refinement, jnp.asarray(positions), jnp.asarray(edges), jnp.asarray(vertices))
        assert got.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(got), expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def _fd_check(fn, s, direction, h=1e-6):
    _, tangent = jax.jvp(fn, (s,), (direction,))
    step = lambda sign: jax.tree.map(lambda a, b: a + sign * h * b, s, direction)  # noqa: E731
    fd = (fn(step(1)) - fn(step(-1))) / (2 * h)
    scale = float(jnp.abs(fd).max())
    assert scale > 1e-4  # the direction moves the points
    np.testing.assert_allclose(np.asarray(tangent), np.asarray(fd), atol=1e-6 * scale)


@pytest.fixture(scope="module")
def chaikin2():
    """An open cage with Chaikin creasing (boundary edges, semi-sharp tags): one compile for all tests here."""
    with jax.enable_x64(True):
        mesh, positions = shape("chaikin2")
        return mesh, jnp.asarray(positions), ccjax.Subdivide(mesh, levels=2), ccjax.LimitSurface(
            mesh, levels=2, evaluator=False)


def test_gradients_match_finite_differences_away_from_integers(chaikin2, x64):
    mesh, x, sub, surf = chaikin2
    rng = np.random.default_rng(1)
    # Away from integers (where the rules change slope) and from zero (where they change).
    edges = jnp.asarray(rng.integers(0, 2, mesh.n_edges) + rng.uniform(0.2, 0.8, mesh.n_edges))
    vertices = jnp.asarray(rng.integers(0, 2, mesh.n_vertices) + rng.uniform(0.2, 0.8, mesh.n_vertices))
    direction = tuple(jnp.asarray(rng.normal(size=n)) for n in (mesh.n_edges, mesh.n_vertices))
    for layer in (sub, surf):  # refined points, limit points
        _fd_check(lambda s: layer(x, edge_sharpness=s[0], vertex_sharpness=s[1]), (edges, vertices), direction)
    # reverse mode agrees with forward mode
    weights = jnp.asarray(rng.normal(size=(sub.n_fine, 3)))
    loss = lambda s: jnp.sum(weights * sub(x, edge_sharpness=s[0], vertex_sharpness=s[1]))  # noqa: E731
    grad = jax.grad(loss)((edges, vertices))
    forward = jax.jvp(loss, ((edges, vertices),), (direction,))[1]
    np.testing.assert_allclose(float(grad[0] @ direction[0] + grad[1] @ direction[1]), float(forward), rtol=1e-10)
    # infinitely sharp and boundary edges carry no gradient; the others do
    infinite = jnp.asarray(rng.random(mesh.n_edges) < 0.3)
    edges = jnp.where(infinite, 12.0, edges)
    grad, _ = jax.grad(loss)((edges, vertices))
    fixed = infinite | jnp.asarray(mesh.is_boundary_edge)
    assert bool(mesh.is_boundary_edge.any()) and float(jnp.abs(jnp.where(fixed, grad, 0.0)).max()) == 0.0
    assert float(jnp.abs(jnp.where(fixed, 0.0, grad)).min(initial=1.0, where=~fixed)) > 0.0


def test_derivative_at_zero_is_the_positive_sides(chaikin2, x64):
    """From zero sharpness (an edge alone, a vertex alone) the points are linear in s on [0, 1], and the
    derivative at 0 is their slope: a fit can start from a smooth cage."""
    mesh, x, sub, _ = chaikin2
    interior_edge = int(np.flatnonzero(~mesh.is_boundary_edge)[0])
    interior_vertex = int(np.flatnonzero(~mesh.is_boundary_vertex)[0])
    zero_e, zero_v = jnp.zeros(mesh.n_edges), jnp.zeros(mesh.n_vertices)
    for one_e, one_v in ((zero_e.at[interior_edge].set(1.0), zero_v), (zero_e, zero_v.at[interior_vertex].set(1.0))):

        def f(t):
            return sub(x, edge_sharpness=t * one_e, vertex_sharpness=t * one_v)

        _, slope = jax.jvp(f, (0.0,), (1.0,))
        secant = (f(0.5) - f(0.0)) / 0.5
        assert float(jnp.abs(secant).max()) > 1e-3
        np.testing.assert_allclose(np.asarray(slope), np.asarray(secant), atol=1e-12)


@pytest.mark.slow
def test_recovers_cubes_semisharp_edge_sharpness_from_zero():
    """The issue's demonstration (also `examples/learn_creases.py`): from zero sharpness, fit the edge
    sharpness to the level-5 points of catmark_cubes_semisharp (its vertex tags kept)."""
    optax = pytest.importorskip("optax")
    mesh, positions = shape("cubes_semisharp")
    sub = ccjax.Subdivide(mesh, levels=5)
    x = jnp.asarray(positions, jnp.float32)
    target = sub(x)

    def loss(s):
        return jnp.mean(jnp.sum((sub(x, edge_sharpness=s) - target) ** 2, axis=-1))

    optimiser = optax.rprop(0.05, eta_plus=1.1)

    @jax.jit
    def step(s, state):
        grad = jax.grad(loss)(s)
        updates, state = optimiser.update(grad, state, s)
        return jnp.clip(optax.apply_updates(s, updates), 0.0, 5.0), state

    s = jnp.zeros(mesh.n_edges)
    state = optimiser.init(s)
    for _ in range(400):
        s, state = step(s, state)
    np.testing.assert_allclose(np.asarray(s), mesh.edge_sharpness, atol=1e-3)
