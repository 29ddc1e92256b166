"""`ccjax fit`: the happy path with bundled data and the error messages for bad files and bad cages."""

import numpy as np
import pytest

import ccjax
from ccjax import cli


def run(capsys, *argv):
    code = cli.main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.slow  # a whole fit (~12 s); the SCAN form below fits in the default run
def test_fit_with_bundled_cage_and_scan(tmp_path, capsys):
    """`ccjax fit spot spot-points -o fitted.obj` needs no file of the user's (`--plot` is exercised by the SCAN
    form below)."""
    out = tmp_path / "fitted.obj"
    refined = tmp_path / "surface.obj"
    code, stdout, stderr = run(
        capsys, "fit", "spot", "spot-points", "-o", str(out), "--points", "1500", "--max-steps", "2",
        "--refined", str(refined), "--refined-levels", "2",
    )
    assert code == 0, stderr
    mesh, positions = ccjax.load_obj(out)
    original, _ = ccjax.bundled_cage("spot")
    assert mesh.n_vertices == original.n_vertices and np.array_equal(mesh.face_sizes, original.face_sizes)
    assert np.isfinite(positions).all()
    assert "symmetric RMS" in stdout and "written to" in stdout
    assert refined.stat().st_size > 0
    assert "\r" not in stderr  # no progress bar when stderr is not a terminal


def test_subdivide_and_info_still_work(tmp_path, capsys):
    code, stdout, _ = run(capsys, "info", "spot")
    assert code == 0 and "Ptex charts" in stdout
    code, _, _ = run(capsys, "subdivide", "spot", str(tmp_path / "s.obj"), "--levels", "1")
    assert code == 0 and (tmp_path / "s.obj").exists()


@pytest.mark.parametrize(
    "cage, scan_text, expected",
    [
        ("missing_cage.obj", "0 0 0\n1 1 1\n", "no such file"),
        ("spot", None, "no such file"),
        ("spot", "", "no points"),
        ("spot", "1 2 nonsense\n", "unreadable"),
        ("nonmanifold", "0 0 0\n1 0 0\n0 1 0\n0 0 1\n", "NON_MANIFOLD_EDGE"),
        ("sphere:0", "0 0 0\n1 0 0\n0 1 0\n0 0 1\n", "sphere:N"),
    ],
)
def test_fit_errors_are_clear(tmp_path, capsys, cage, scan_text, expected):
    if cage == "nonmanifold":  # three quads on one edge
        cage = tmp_path / "fin.obj"
        vertices = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 1 -1 0\nv 0 -1 0\nv 1 0 1\nv 0 0 1\n"
        cage.write_text(vertices + "f 1 2 3 4\nf 2 1 6 5\nf 1 2 7 8\n")
        cage = str(cage)
    scan = tmp_path / "scan.xyz"
    if scan_text is not None:
        scan.write_text(scan_text)
    code, _, stderr = run(capsys, "fit", cage, str(scan), "-o", str(tmp_path / "out.obj"))
    assert code == 2
    assert stderr.startswith("ccjax: error:") and expected in stderr
    assert not (tmp_path / "out.obj").exists()


def test_fit_rejects_unknown_scan_formats(tmp_path, capsys):
    scan = tmp_path / "scan.las"
    scan.write_bytes(b"\x00\x01")
    code, _, stderr = run(capsys, "fit", "spot", str(scan), "-o", str(tmp_path / "out.obj"))
    assert code == 2 and "unsupported scan format" in stderr and ".ply" in stderr


def test_fit_without_matplotlib_says_how_to_install(tmp_path, capsys, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    code, _, stderr = run(capsys, "fit", "spot", "spot-points", "-o", str(tmp_path / "o.obj"), "--plot", "x.png")
    assert code == 2 and "pip install 'ccjax[plot]'" in stderr


@pytest.mark.slow  # ~29 s; fit_scan itself runs in tests/test_fit_scan.py by default
def test_fit_a_scan_builds_its_own_cage(tmp_path, capsys):
    """`ccjax fit SCAN -o CAGE.obj --faces N --plot fit.png`: the README's first command on a tiny budget."""
    out, picture = tmp_path / "cage.obj", tmp_path / "fit.png"
    code, stdout, stderr = run(
        capsys, "fit", "nefertiti", "-o", str(out), "--faces", "60", "--points", "2000", "--max-steps", "3",
        "--plot", str(picture),
    )
    assert code == 0, stderr
    mesh, positions = ccjax.load_obj(out)
    assert 40 <= mesh.n_faces <= 80 and np.isin(mesh.face_sizes, [3, 4, 5]).all() and np.isfinite(positions).all()
    for stage in ("surface:", "cage:", "fit 1/1:", "metrics:", "written to"):
        assert stage in stdout
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["fit", "a.obj", "b.ply", "c.ply"], "SCAN or CAGE SCAN"),
        (["fit", "spot", "spot-points", "--cage", "spot"], "not both"),
        (["fit", "nefertiti", "--faces", "3"], "at least 8"),
    ],
)
def test_fit_scan_form_errors(tmp_path, capsys, argv, message):
    code, _, stderr = run(capsys, *argv, "-o", str(tmp_path / "o.obj"))
    assert code == 2 and message in stderr


@pytest.mark.parametrize(
    "argv, expected",
    [
        ([], "lifted"),  # by name: fit_scan gives a point cloud the surface -> scan term
        (["--method", "closest_point"], "closest_point"),
        (["--coverage", "0.3"], ccjax.Lifted(coverage=0.3)),
        (["--robust", "cauchy"], ccjax.Lifted(robust="cauchy")),
    ],
)
def test_fit_options_name_the_method_unless_they_change_it(argv, expected):
    args = cli.build_parser().parse_args(["fit", "scan.ply", "-o", "out.obj", *argv])
    method = cli._fit_method(args)
    assert method == expected if isinstance(expected, str) else (
        type(method) is type(expected) and (method.robust, method.coverage) == (expected.robust, expected.coverage))
