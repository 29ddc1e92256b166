"""Seeded fuzzing (cases in `fuzzing.py`): every case returns a valid result or raises a documented ccjax error.

`benchmarks/fuzz.py --cases 20000 --seed S` runs the long campaign. Escapes found by fuzzing are regression
tests in the files of their modules (`test_obj.py`, `test_validate.py`, `test_tags.py`, `test_stencil.py`,
`test_subdivision.py`) and below (scans, the limit evaluator's input checks).
"""

import numpy as np
import pytest

import ccjax
import fuzzing
from helpers import shape

HOST_SEED, DEVICE_SEED = 2026, 13


def test_fuzzing_host_entry_points_gives_no_escapes():
    report = fuzzing.run_cases(fuzzing.HOST_CASES, 2500, HOST_SEED, weights=fuzzing.HOST_WEIGHTS, time_limit=30.0)
    assert not report.escapes, report.summary()
    counts = report.counts()
    assert set(counts) == set(fuzzing.HOST_CASES)  # every case ran, and each both succeeds and fails sometimes
    assert all(ok > 0 and error > 0 for name, (ok, error, _, _) in counts.items() if name != "obj_equivalent")


@pytest.mark.slow  # ~15 s; the host entry points are fuzzed in the default run
def test_fuzzing_device_entry_points_gives_no_escapes():
    report = fuzzing.run_cases(fuzzing.DEVICE_CASES, 12, DEVICE_SEED, time_limit=60.0)
    assert not report.escapes, report.summary()
    assert sum(o.kind == "ok" for o in report.outcomes) >= 4


def test_the_oracle_catches_escapes(tmp_path):
    def raises_type_error(rng, tmp):
        raise TypeError("boom")

    def returns_nan(rng, tmp):
        fuzzing.check_finite(np.array([np.nan]), "x")

    def warns(rng, tmp):
        np.float32(1e30) * np.float32(1e30)

    def raises_ccjax_error(rng, tmp):
        ccjax.Mesh([])

    kinds = [fuzzing.run_case(name, case, 0, 0, tmp_path).kind
             for name, case in [("a", raises_type_error), ("b", returns_nan), ("c", warns), ("d", raises_ccjax_error)]]
    assert kinds == ["escape", "escape", "escape", "error"]
    replay = [fuzzing.run_cases(fuzzing.HOST_CASES, 1, 5, only=k).outcomes[0] for k in (3, 3)]
    assert replay[0].name == replay[1].name and replay[0].detail == replay[1].detail  # a case replays alone


# ---------------------------------------------------------------------------------- scans (io/_scan.py)


def test_scan_point_count_must_be_a_positive_integer(tmp_path):
    path = tmp_path / "scan.xyz"
    path.write_text("0 0 0\n1 0 0\n0 1 0\n")
    for n_points in (0, -1, 2.5, "10", True):
        with pytest.raises(ccjax.InputError, match="n_points must be a positive integer"):
            ccjax.load_scan(path, n_points=n_points)
    assert ccjax.load_scan(path, n_points=2)[0].shape == (2, 3)


def test_scan_mesh_inside_an_npz_is_checked(tmp_path):
    path = tmp_path / "scan.npz"
    np.savez(path, points=np.eye(3), vertices=np.eye(3), faces=np.array([[0, 1, 5]]))
    with pytest.raises(ccjax.InputError, match="'faces' must be an \\(m, 3\\) int array of indices"):
        ccjax.load_scan(path)
    np.savez(path, points=np.eye(3), vertices=np.eye(3), faces=np.zeros((0, 3), int))
    with pytest.raises(ccjax.InputError, match="without area"):
        ccjax.load_scan(path, n_points=10)  # was an IndexError inside trimesh's sampler


def test_scan_with_complex_or_huge_coordinates(tmp_path):
    path = tmp_path / "scan.npy"
    np.save(path, np.ones((4, 3)) * (1 + 1j))
    with pytest.raises(ccjax.InputError, match="real numeric array"):
        ccjax.load_scan(path)  # was a ComplexWarning and the imaginary part dropped
    mesh_path = tmp_path / "huge.obj"
    mesh_path.write_text("v 0 0 0\nv 1e300 0 0\nv 0 1e300 0\nf 1 2 3\n")
    points, surface = ccjax.load_scan(mesh_path)
    assert np.isfinite(points).all() and len(surface.faces) == 1  # trimesh's vertex merging would overflow
    with pytest.raises(ccjax.InputError, match="area overflows"):
        ccjax.load_scan(mesh_path, n_points=5)


def test_unknown_bundled_names_are_input_errors():
    with pytest.raises(ccjax.InputError, match="unknown bundled cage"):
        ccjax.bundled_cage("bogus")
    with pytest.raises(ccjax.InputError, match="unknown bundled scan"):
        ccjax.bundled_scan("bogus")


# ------------------------------------------------------------ the evaluator's input checks (once open problems)


def test_limit_evaluate_rejects_bad_derivative_orders_with_input_error():
    mesh, positions = shape("cube")
    ev = ccjax.LimitEvaluator(mesh)
    for derivatives in (3, -1, 1.0):
        with pytest.raises(ccjax.InputError):
            ev.evaluate(positions, [0], [0.5], [0.5], derivatives=derivatives)


def test_limit_evaluator_rejects_nan_and_overflowing_points():
    mesh, positions = shape("cube")
    ev = ccjax.LimitEvaluator(mesh)
    for bad in (np.nan, np.inf, 1e300):
        points = positions.copy()
        points[3, 1] = bad
        with pytest.raises(ccjax.InputError):
            ev(points, [0], [0.5], [0.5])


def test_limit_evaluator_rejects_non_numeric_points():
    mesh, positions = shape("cube")
    ev = ccjax.LimitEvaluator(mesh)
    for bad in (positions.astype(object), None, positions.astype(str)):
        with pytest.raises(ccjax.InputError):
            ev(bad, [0], [0.5], [0.5])


# Escapes of the 20,000-case run (`benchmarks/fuzz.py --cases 20000 --seed 13`), fixed.


def test_subdivision_operator_rejects_non_floating_dtypes_at_every_level():
    mesh, _ = shape("cube")  # case 235 (and 14 more): dtype="int32" at levels >= 1 built integer weights
    for levels in (0, 1, 2):
        for dtype in ("int32", "bool", "not a dtype"):
            with pytest.raises(ccjax.InputError, match="dtype"):
                ccjax.subdivision_operator(mesh, levels, dtype=dtype)


def test_subdivision_operator_applies_to_empty_batched_columns():
    mesh, _ = shape("cube")  # case 11059 (an oracle error: a (2, V, 0) batch)
    op = ccjax.subdivision_operator(mesh, 1)
    assert np.asarray(op(np.zeros((2, mesh.n_vertices, 0)))).shape == (2, op.shape[0], 0)


def test_limit_evaluator_with_holes_takes_no_points_of_any_dtype():
    mesh, positions = shape("cube")  # case 18878: empty float chart indices on a mesh with holes
    ev = ccjax.LimitEvaluator(mesh.with_tags(holes=[1]))
    empty = np.zeros(0)
    assert np.asarray(ev(positions, empty, empty, empty)).shape == (0, 3)


@pytest.mark.parametrize("case", [1686, 10818])
def test_distances_to_a_collapsed_limit_surface_raise_no_numpy_warnings(case):
    """Escapes of the final 20,000-case run (seed 13): `surface_distance` to a sphere cage collapsed onto its
    targets' centroid (`inflate=0`) warned from gpytoolbox's barycentric coordinates of degenerate triangles."""
    cases, weights = fuzzing.campaign(device=True, device_share=0.02)
    report = fuzzing.run_cases(cases, 1, 13, weights=weights, errors=fuzzing.accepted_errors(), only=case)
    assert report.outcomes[0].name == "cages"
    assert not report.escapes, report.summary()
