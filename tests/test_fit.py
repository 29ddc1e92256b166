"""Cage fitting (`ccjax.fit_cage`): correspondences, the matrix-free solvers, recovery of
Spot from a perturbed start with both methods, robust losses, bad input, reported failures.

All fits share one cage topology and one number of points, so the solves compile once per method.
"""

import io

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest
from helpers import DATA, diagonal, shape

import ccjax
from ccjax._fit.linear import CGLS, SchurCG, Truncated
from ccjax._fit.progress import Progress
from ccjax._fit.regularizers import Regularization, resolve_regularization, umbrella_laplacian
from ccjax._fit.residuals import robust_weights

N_POINTS = 1500


@pytest.fixture(scope="module")
def spot():
    mesh, positions = shape("spot")
    return mesh, positions


@pytest.fixture(scope="module")
def scan():
    _, surface = ccjax.bundled_scan("spot")
    return ccjax.sample_surface(surface, N_POINTS, seed=1), surface


def perturbed(mesh, positions, diag, noise=0.02, seed=0):
    laplacian = umbrella_laplacian(mesh)
    start = positions.copy()
    for _ in range(3):
        start = start - 0.5 * (laplacian @ start)
    rng = np.random.default_rng(seed)
    return start + noise * diag * rng.standard_normal(start.shape) / np.sqrt(3)


# ------------------------------------------------------------------------------------------ linear solvers


def _layout_problem(rng, V=6, n=25, m=9):
    W = jnp.asarray(rng.standard_normal((n, V)))
    R = jnp.asarray(rng.standard_normal((m, V)))
    A = jnp.asarray(rng.standard_normal((n, 3, 2)))

    def fn(z):
        P, uv = z
        data = W @ P + jnp.einsum("nij,nj->ni", A, uv) + jnp.sin(uv[:, :1]) * jnp.sum(P[:2])
        return data, R @ P

    z = (jnp.asarray(rng.standard_normal((V, 3))), jnp.asarray(rng.standard_normal((n, 2))))
    f, lin = jax.linearize(fn, z)
    return f, lx.FunctionLinearOperator(lin, jax.eval_shape(lambda: z))


def test_schur_cg_solves_the_damped_lifted_step(x64):
    """SchurCG eliminates the (u, v) blocks exactly: it matches a dense least-squares solve of [J; sqrt(l) I]."""
    f, jac = _layout_problem(np.random.default_rng(0))
    lam = 0.7
    struct = jac.in_structure()
    damped = lx.FunctionLinearOperator(lambda y: (jac.mv(y), jax.tree.map(lambda a: jnp.sqrt(lam) * a, y)), struct)
    vector = (f, jax.tree.map(lambda s: jnp.zeros(s.shape), struct))
    sol = lx.linear_solve(damped, vector, SchurCG(rtol=1e-12, max_steps=300, uv_damping=1.0))
    M = np.asarray(jac.as_matrix())
    b = np.concatenate([np.ravel(x) for x in f])
    augmented = np.vstack([M, np.sqrt(lam) * np.eye(M.shape[1])])
    expected = np.linalg.lstsq(augmented, np.concatenate([b, np.zeros(M.shape[1])]), rcond=None)[0]
    got = np.concatenate([np.ravel(sol.value[0]), np.ravel(sol.value[1])])
    assert np.abs(got - expected).max() < 1e-4 * np.abs(expected).max()


def test_cgls_matches_lstsq_and_truncation_counts_as_success(x64):
    rng = np.random.default_rng(1)
    A = rng.standard_normal((60, 15))
    b = rng.standard_normal(60)
    op = lx.MatrixLinearOperator(jnp.asarray(A))
    sol = lx.linear_solve(op, jnp.asarray(b), CGLS(rtol=1e-12, max_steps=200))
    assert np.abs(np.asarray(sol.value) - np.linalg.lstsq(A, b, rcond=None)[0]).max() < 1e-8
    truncated = lx.linear_solve(op, jnp.asarray(b), Truncated(lx.LSMR(rtol=1e-12, atol=1e-12, max_steps=2)))
    assert truncated.result == lx.RESULTS.successful
    plain = lx.linear_solve(op, jnp.asarray(b), lx.LSMR(rtol=1e-12, atol=1e-12, max_steps=2), throw=False)
    assert plain.result != lx.RESULTS.successful


# ------------------------------------------------------------------------------------------------ fits


@pytest.fixture(scope="module")
def fits(spot, scan):
    mesh, positions = spot
    points, _ = scan
    start = perturbed(mesh, positions, diagonal(points))
    results = {
        method: ccjax.fit_cage(mesh, start, points, method=method, max_steps=10, progress=False)
        for method in ("lifted", "closest_point")
    }
    return start, results


@pytest.mark.parametrize("method", ["lifted", "closest_point"])
def test_spot_recovery_from_a_perturbed_start(method, spot, scan, fits):
    """Both methods bring the limit surface from ~2.5% to under 0.12% of the diagonal (symmetric RMS)."""
    mesh, _ = spot
    points, surface = scan
    start, results = fits
    result = results[method]
    before = ccjax.surface_distance(mesh, start, points, surface, levels=3, n_samples=5000)
    after = ccjax.surface_distance(mesh, result.positions, points, surface, levels=3, n_samples=5000)
    assert before.relative()["rms"] > 0.015
    assert after.relative()["rms"] < 0.0012
    assert after.relative()["max"] < 0.02
    assert result.successful and result.method == method
    history = result.history
    assert len(history) == result.n_iterations + 1
    assert history.rms[-1] < 0.1 * history.rms[0]
    assert np.all(np.diff(history.time) >= 0) and np.all(history.step_time >= 0)


def test_fit_result_fields(spot, scan, fits):
    mesh, _ = spot
    points, _ = scan
    _, results = fits
    result = results["lifted"]
    face, u, v = result.correspondences
    assert result.positions.shape == (mesh.n_vertices, 3) and np.isfinite(result.positions).all()
    assert face.shape == u.shape == v.shape == (len(points),)
    assert face.min() >= 0 and face.max() < mesh.n_ptex_faces
    assert (u >= 0).all() and (u <= 1).all() and (v >= 0).all() and (v <= 1).all()
    on_surface = np.asarray(ccjax.LimitEvaluator(mesh)(jnp.asarray(result.positions), face, u, v))
    distances = np.linalg.norm(on_surface - points, axis=1)
    assert np.allclose(distances, result.distances, atol=1e-5 * result.diagonal)
    assert result.result in (ccjax.FIT_RESULTS.converged, ccjax.FIT_RESULTS.max_iterations)
    assert result.message and "FitResult(" in repr(result)


def test_robust_loss_downweights_outliers(spot, scan):
    """With 10% gross outliers, Cauchy IRLS gives them tiny weights and fits the inliers far better."""
    mesh, positions = spot
    points, surface = scan
    rng = np.random.default_rng(3)
    diag = diagonal(points)
    corrupt = points.copy()
    outliers = rng.choice(len(points), len(points) // 10, replace=False)
    normal_ish = rng.standard_normal((len(outliers), 3))
    corrupt[outliers] += 0.08 * diag * normal_ish / np.linalg.norm(normal_ish, axis=1, keepdims=True)
    inliers = np.setdiff1d(np.arange(len(points)), outliers)
    plain = ccjax.fit_cage(mesh, positions, corrupt, max_steps=4, progress=False)
    robust = ccjax.fit_cage(mesh, positions, corrupt, robust="cauchy", max_steps=4, progress=False)
    assert np.median(robust.weights[outliers]) < 0.05 * np.median(robust.weights[inliers])
    assert np.all(plain.weights == 1)
    truth = points[inliers]
    plain_error = ccjax.surface_distance(mesh, plain.positions, truth, surface, levels=3, n_samples=5000)
    robust_error = ccjax.surface_distance(mesh, robust.positions, truth, surface, levels=3, n_samples=5000)
    assert robust_error.rms < 0.5 * plain_error.rms


def test_robust_weights():
    e = np.array([0.0, 0.5, 1.0, 2.0, 10.0])
    assert np.allclose(robust_weights(e, None, 1.0), 1)
    assert np.allclose(robust_weights(e, "huber", 1.0), [1, 1, 1, 0.5, 0.1])
    assert np.allclose(robust_weights(e, "cauchy", 1.0), 1 / (1 + e**2))


# ------------------------------------------------------------------------------------- input and failures


@pytest.mark.parametrize(
    "targets, message",
    [
        (np.zeros((0, 3)), "no points"),
        (np.array([[0.0, 0.0, np.nan], [1.0, 1.0, 1.0]]), "NaN"),
        (np.zeros((10, 2)), "shape"),
        (np.zeros(30), "shape"),
        (np.ones((5, 3)), "span no volume"),
    ],
)
def test_bad_targets_raise(spot, targets, message):
    mesh, positions = spot
    with pytest.raises(ccjax.InputError, match=message):
        ccjax.fit_cage(mesh, positions, targets, progress=False)


def test_bad_arguments_raise(spot, scan):
    mesh, positions = spot
    points, _ = scan
    with pytest.raises(ccjax.InputError, match="shape"):
        ccjax.fit_cage(mesh, positions[:-1], points, progress=False)
    bad = positions.copy()
    bad[7] = np.inf
    with pytest.raises(ccjax.InputError, match="7"):
        ccjax.fit_cage(mesh, bad, points, progress=False)
    with pytest.raises(ValueError, match="method"):
        ccjax.fit_cage(mesh, positions, points, method="icp", progress=False)
    with pytest.raises(ValueError, match="levels"):
        ccjax.fit_cage(mesh, positions, points, levels=0, progress=False)
    with pytest.raises(ValueError, match="robust"):
        ccjax.fit_cage(mesh, positions, points, robust="tukey", progress=False)
    with pytest.raises(TypeError, match="mesh"):
        ccjax.fit_cage(positions, positions, points, progress=False)
    with pytest.raises(ValueError, match="smoothness"):
        Regularization(smoothness=-1.0)


def test_regularization_resolution():
    assert resolve_regularization(None).smoothness == 0 and resolve_regularization(None).pull == 0
    constant = resolve_regularization(0.01)
    assert constant.smoothness_at(0) == constant.smoothness_at(9) == 0.01
    default = Regularization()
    assert default.smoothness_at(0) == 0.1 and default.smoothness_at(50) == default.smoothness
    assert resolve_regularization({"pull": 0.5}).pull == 0.5


class _PoisonedEvaluator(eqx.Module):
    """The limit evaluator, but NaN once the cage differs from the one it was made with."""

    inner: ccjax.LimitEvaluator
    start: jax.Array

    def _poison(self, points, value):
        moved = jnp.max(jnp.abs(points - self.start.astype(points.dtype))) > 1e-3
        return jnp.where(moved, jnp.nan, value)

    def __call__(self, points, face, u, v):
        return self._poison(points, self.inner(points, face, u, v))

    def evaluate(self, points, face, u, v, derivatives=1):
        out = self.inner.evaluate(points, face, u, v, derivatives=derivatives)
        return type(out)(*(self._poison(points, o) for o in out))


def test_nan_during_the_fit_is_reported_never_returned(spot, scan):
    mesh, positions = spot
    points, _ = scan
    start = perturbed(mesh, positions, diagonal(points))
    # The fit normalises coordinates, so poison relative to the normalised start.
    lo, hi = points.min(0), points.max(0)
    normalised = (start - 0.5 * (lo + hi)) / np.linalg.norm(hi - lo)
    poisoned = _PoisonedEvaluator(ccjax.LimitEvaluator(mesh), jnp.asarray(normalised))
    kwargs = {"method": "closest_point", "evaluator": poisoned, "max_steps": 3, "progress": False}
    with pytest.raises(ccjax.FitError, match="NaN") as info:
        ccjax.fit_cage(mesh, start, points, **kwargs)
    assert np.allclose(info.value.result.positions, start)
    result = ccjax.fit_cage(mesh, start, points, throw=False, **kwargs)
    assert result.result == ccjax.FIT_RESULTS.fit_nonfinite and not result.successful
    assert np.isfinite(result.positions).all() and np.allclose(result.positions, start)


# ---------------------------------------------------------------------------------------- tools around


def test_progress_bar_only_on_terminals():
    quiet = io.StringIO()
    bar = Progress(10, "fit", stream=quiet)
    bar.update(3, loss=0.5)
    bar.close()
    assert quiet.getvalue() == ""
    loud = io.StringIO()
    bar = Progress(10, "fit", stream=loud, force=True)
    bar.update(5, loss=0.25, rms=0.001)
    bar.close()
    text = loud.getvalue()
    assert text.startswith("\r") and "5/10" in text and "loss 0.25" in text and "ETA" in text
    assert text.endswith("\n")


def test_load_scan_formats_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    points = rng.standard_normal((50, 3))
    xyz = tmp_path / "scan.xyz"
    np.savetxt(xyz, np.hstack([points, rng.standard_normal((50, 3))]))  # extra columns (normals) ignored
    assert np.allclose(ccjax.load_scan(xyz)[0], points)
    npy = tmp_path / "scan.npy"
    np.save(npy, points)
    assert np.allclose(ccjax.load_scan(npy)[0], points)
    mesh, positions = ccjax.sphere_cage(3)
    ply = tmp_path / "sphere.ply"
    ccjax.to_trimesh(mesh, positions).export(ply)
    loaded, surface = ccjax.load_scan(ply)
    assert surface is not None and len(loaded) == mesh.n_vertices
    sampled, _ = ccjax.load_scan(ply, n_points=300)
    assert sampled.shape == (300, 3)
    (tmp_path / "empty.xyz").write_text("# nothing\n")
    with pytest.raises(ccjax.InputError, match="no points"):
        ccjax.load_scan(tmp_path / "empty.xyz")
    (tmp_path / "bad.xyz").write_text("1 2 x\n")
    with pytest.raises(ccjax.InputError, match="unreadable"):
        ccjax.load_scan(tmp_path / "bad.xyz")
    (tmp_path / "scan.abc").write_text("1 2 3\n")
    with pytest.raises(ccjax.InputError, match="unsupported"):
        ccjax.load_scan(tmp_path / "scan.abc")
    (tmp_path / "broken.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(ccjax.InputError, match="cannot read"):
        ccjax.load_scan(tmp_path / "broken.ply")
    with pytest.raises(FileNotFoundError):
        ccjax.load_scan(tmp_path / "missing.ply")


def test_sphere_cage_and_surface_distance():
    mesh, positions = ccjax.sphere_cage(4)
    assert mesh.n_faces == 96 and mesh.n_vertices == 98 and (mesh.face_sizes == 4).all()
    assert ccjax.to_trimesh(mesh, positions).is_watertight
    surface = ccjax.limit_surface_mesh(mesh, positions, levels=4)
    own = ccjax.surface_distance(mesh, positions, np.asarray(surface.vertices), surface, levels=4, n_samples=2000)
    assert own.rms < 1e-9 and own.max < 1e-9
    shifted = ccjax.surface_distance(mesh, positions + [0.01, 0, 0], np.asarray(surface.vertices), surface, levels=4)
    assert 0.003 < shifted.rms < 0.011 and shifted.max <= 0.0101
    points = np.random.default_rng(0).standard_normal((500, 3)) * [3.0, 1.0, 0.5] + 7.0
    _, stretched = ccjax.enclosing_sphere_cage(points, n=4)
    extent = np.ptp(stretched, axis=0)
    assert extent[0] > 2.5 * extent[2] and np.allclose(stretched.mean(0), 7.0, atol=0.5)


def test_bundled_scan_is_spot():
    points, surface = ccjax.bundled_scan("spot")
    assert points.shape == (20000, 3) and surface.is_watertight
    assert abs(diagonal(points) - diagonal(surface.vertices)) < 0.01 * diagonal(points)
    assert (DATA / "spot_control_mesh.obj").exists()


def test_float64_fit_of_an_open_cage(x64):
    """Under float64, an open cage (a bent 4x4 grid: boundaries, clamped walks) recovers a surface of its own
    family to near float64-solver precision."""
    from helpers import grid

    faces, flat = grid(4, 4)
    mesh = ccjax.Mesh(faces, len(flat))
    target_cage = flat + np.stack([0 * flat[:, 0], 0 * flat[:, 0], 0.15 * (flat[:, 0] - 2) ** 2], axis=1)
    surface = ccjax.limit_surface_mesh(mesh, target_cage, levels=4)
    points = ccjax.sample_surface(surface, 800, seed=4)
    result = ccjax.fit_cage(mesh, flat, points, method="closest_point", regularization=1e-6, max_steps=6,
                            progress=False)
    assert result.positions.dtype == np.float64
    assert result.rms < 2e-4 * result.diagonal
    assert result.history.rms[-1] < 0.02 * result.history.rms[0]
