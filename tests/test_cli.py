"""The `ccjax` command line: subdivide and info."""

import subprocess
import sys

import numpy as np

import ccjax
from ccjax.cli import main
from helpers import DATA


def test_subdivide_writes_the_refined_obj(tmp_path, capsys):
    out = tmp_path / "cube2.obj"
    assert main(["subdivide", str(DATA / "catmark_cube.obj"), str(out), "--levels", "2"]) == 0
    mesh, positions = ccjax.load_obj(out)
    assert (mesh.n_vertices, mesh.n_faces) == (98, 96)
    cube, cube_positions = ccjax.load_obj(DATA / "catmark_cube.obj")
    np.testing.assert_allclose(positions, ccjax.subdivide(cube, cube_positions, 2)[1], atol=1e-7)
    assert "98 vertices" in capsys.readouterr().out


def test_subdivide_limit_writes_limit_positions(tmp_path):
    out = tmp_path / "cube_limit.obj"
    assert main(["subdivide", str(DATA / "catmark_cube.obj"), str(out), "--levels", "1", "--limit"]) == 0
    mesh, positions = ccjax.load_obj(out)
    cube, cube_positions = ccjax.load_obj(DATA / "catmark_cube.obj")
    # the limit positions of a refined vertex are the positions its own refinements converge to
    deep_mesh, deep = ccjax.subdivide(cube, cube_positions, 7)
    np.testing.assert_allclose(positions, deep[: mesh.n_vertices], atol=2e-4)
    assert mesh == ccjax.hierarchy(cube, 1).mesh


def test_subdivide_bundled_cage_by_name(tmp_path):
    out = tmp_path / "spot.obj"
    assert main(["subdivide", "spot", str(out), "--levels", "1"]) == 0
    assert ccjax.load_obj(out)[0].n_faces == 4 * 160 + 3 * 4 + 5 * 16


def test_info_describes_the_cage(capsys):
    assert main(["info", str(DATA / "catmark_tent.obj")]) == 0
    text = capsys.readouterr().out
    assert "vertices: 16" in text and "boundary edges: 12" in text and "boundary rule: edge_only" in text


def test_errors_are_one_line_messages(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing.obj")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nf 1 2 3\n")
    assert main(["subdivide", str(bad), str(tmp_path / "o.obj")]) == 2
    assert "bad.obj:2: face vertex index 2 out of range" in capsys.readouterr().err
    assert main(["info", str(DATA / "catmark_fan.obj")]) == 2
    assert "NON_MANIFOLD_EDGE" in capsys.readouterr().err
    assert main(["subdivide", str(DATA / "catmark_cube.obj"), str(tmp_path / "o.obj"), "--levels", "-1"]) == 2


def test_console_entry_point_runs_as_a_module(tmp_path):
    result = subprocess.run([sys.executable, "-m", "ccjax", "info", str(DATA / "catmark_cube.obj")],
                            capture_output=True, text=True, cwd=tmp_path,
                            env={"PYTHONPATH": str(DATA.parents[1]), "PATH": ""})
    assert result.returncode == 0, result.stderr
    assert "vertices: 8" in result.stdout


def test_the_program_keeps_compiled_code_in_a_persistent_cache_unless_told_not_to(tmp_path):
    cube = str(DATA / "catmark_cube.obj")
    env = dict(__import__("os").environ, CCJAX_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env.pop("CCJAX_NO_CACHE", None)
    command = [sys.executable, "-m", "ccjax", "subdivide", cube, str(tmp_path / "out.obj"), "--levels", "1", "--limit"]
    subprocess.run(command, check=True, env=env, capture_output=True)
    assert any((tmp_path / "cache").iterdir())
    subprocess.run(command + ["--no-cache"], check=True, env=dict(env, CCJAX_CACHE_DIR=str(tmp_path / "none")),
                   capture_output=True)
    assert not (tmp_path / "none").exists()
