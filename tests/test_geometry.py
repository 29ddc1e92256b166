"""Mesh geometry (`_layers/geometry.py`): normals, area, volume, Laplacian energy by hand and by finite
differences; curvature of a sphere's parametrisation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import shape

import ccjax


@pytest.fixture(scope="module")
def cube():
    mesh, positions = shape("cube")  # a cube of side 2 centred at the origin, faces counter-clockwise outside
    positions[:, :2] = np.sign(np.round(positions[:, :2])) * np.sqrt(2.0)  # the file's 1.414214, exactly
    return jnp.asarray(mesh.face_verts.reshape(-1, 4)), positions


def test_unit_cube_by_hand(cube, x64):
    faces, positions = cube
    x = jnp.asarray(positions)
    f = np.asarray(faces)
    side = float(np.linalg.norm(positions[f[0, 0]] - positions[f[0, 1]]))
    np.testing.assert_allclose(float(ccjax.surface_area(x, faces)), 6 * side**2, rtol=1e-14)
    np.testing.assert_allclose(float(ccjax.enclosed_volume(x, faces)), side**3, rtol=1e-14)
    np.testing.assert_allclose(float(ccjax.enclosed_volume(x + 5.0, faces)), side**3, rtol=1e-12)
    normals = np.asarray(ccjax.face_normals(x, faces))
    centres = positions[np.asarray(faces)].mean(axis=1)
    np.testing.assert_allclose(normals, centres / np.linalg.norm(centres, axis=1, keepdims=True), atol=1e-14)
    np.testing.assert_allclose(np.asarray(ccjax.vertex_normals(x, faces)),
                               positions / np.linalg.norm(positions, axis=1, keepdims=True), atol=1e-14)
    # each vertex's neighbours average to a third of the way along the cube's diagonal
    np.testing.assert_allclose(float(ccjax.laplacian_energy(x, faces)), 8 * 3 * (side / 3) ** 2, rtol=1e-14)


def test_laplacian_energy_by_hand_on_a_boundary():
    square = jnp.asarray([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    # every vertex of a lone quad has two boundary neighbours of weight 1/2: L x = (0.5, 0.5) per corner
    np.testing.assert_allclose(float(ccjax.laplacian_energy(square, jnp.asarray([[0, 1, 2, 3]]))), 2.0)


def test_gradients_match_finite_differences_and_batches(cube, x64):
    faces, positions = cube
    rng = np.random.default_rng(0)
    x = jnp.asarray(positions + 0.1 * rng.normal(size=positions.shape))
    direction = jnp.asarray(rng.normal(size=positions.shape))
    weights = rng.normal(size=4)

    def combined(x, f):  # one compiled function for all four: a random combination
        normal = jnp.sum(ccjax.vertex_normals(x, f)[:, 0] * jnp.arange(8.0))
        return (weights[0] * ccjax.surface_area(x, f) + weights[1] * ccjax.enclosed_volume(x, f)
                + weights[2] * ccjax.laplacian_energy(x, f) + weights[3] * normal)

    grad = jax.jit(jax.grad(combined))(x, faces)
    h, fn = 1e-6, jax.jit(combined)
    fd = (fn(x + h * direction, faces) - fn(x - h * direction, faces)) / (2 * h)
    np.testing.assert_allclose(float(jnp.sum(grad * direction)), float(fd), rtol=1e-7)
    xs = jnp.stack([x, 2.0 * x])
    np.testing.assert_allclose(np.asarray(ccjax.enclosed_volume(xs, faces)),
                               [float(ccjax.enclosed_volume(x, faces)), 8 * float(ccjax.enclosed_volume(x, faces))])
    assert ccjax.face_normals(xs, faces).shape == (2, 6, 3) and ccjax.vertex_normals(xs, faces).shape == (2, 8, 3)
    # no NaN in gradients at degenerate faces
    flat = x.at[:, 2].set(0.0).at[1].set(x[0])
    assert bool(jnp.isfinite(jax.grad(ccjax.surface_area)(flat, faces)).all())


def test_curvature_of_a_sphere(x64):
    """On the sphere of radius r, outward normal: mean 1 / r, Gaussian 1 / r^2 (any parametrisation)."""
    r = 2.5
    theta, phi = jnp.asarray([0.4, 1.1, 2.0]), jnp.asarray([0.3, 2.5, -1.0])

    def p(t, f):
        return r * jnp.stack([jnp.sin(t) * jnp.cos(f), jnp.sin(t) * jnp.sin(f), jnp.cos(t)], axis=-1)

    d = lambda f, i: jax.jit(jax.vmap(jax.jacfwd(f, argnums=i)))(theta, phi)  # noqa: E731
    du, dv = d(p, 0), d(p, 1)  # theta, then phi: du x dv points outward
    derivs = ccjax.LimitSecondDerivatives(p(theta, phi), du, dv, d(jax.jacfwd(p, 0), 0), d(jax.jacfwd(p, 0), 1),
                                          d(jax.jacfwd(p, 1), 1))
    c = ccjax.curvature(derivs)
    np.testing.assert_allclose(np.asarray(c.mean), 1 / r, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(c.gaussian), 1 / r**2, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(c.normal), np.asarray(p(theta, phi)) / r, atol=1e-12)
    zero = ccjax.curvature(derivs._replace(du=jnp.zeros_like(du)))
    assert float(jnp.abs(zero.mean).max()) == 0.0 and bool(jnp.isfinite(zero.gaussian).all())


def test_bad_shapes_raise_input_errors(cube):
    faces, positions = cube
    with pytest.raises(ccjax.InputError, match="n_vertices, 3"):
        ccjax.surface_area(jnp.ones((8, 2)), faces)
    with pytest.raises(ccjax.InputError, match="faces must be an int array"):
        ccjax.enclosed_volume(jnp.asarray(positions), faces.astype(jnp.float32))
