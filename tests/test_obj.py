"""OBJ reading and writing with OpenSubdiv tags: every record, tag and malformed line."""

import numpy as np
import pytest
import trimesh

import ccjax
from helpers import DATA, shape


def _write(tmp_path, text, name="m.obj"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_reads_polygons_with_texture_and_normal_indices_and_negative_indices(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nvt 0 0\nvn 0 0 1\n" "f 1/1/1 2/1/1 3/1/1 4/1/1\nf 2//1 5//1 -3\n"
    mesh, positions = ccjax.load_obj(_write(tmp_path, text))
    assert mesh.faces_list() == [[0, 1, 2, 3], [1, 4, 2]]
    assert positions.shape == (5, 3)


def test_reads_opensubdiv_tags():
    mesh, _ = shape("cube_creases1")
    assert mesh.boundary == "edge_only"  # interpolateboundary 2
    assert np.count_nonzero(mesh.edge_sharpness) == 12
    mesh, _ = shape("dart_edgecorner")
    assert mesh.boundary == "edge_and_corner"
    mesh, _ = ccjax.load_obj(DATA / "catmark_chaikin1.obj")
    assert mesh.crease_method == "chaikin"
    mesh, _ = ccjax.load_obj(DATA / "catmark_smoothtris1.obj")
    assert mesh.triangle_rule == "smooth"
    mesh, _ = ccjax.load_obj(DATA / "catmark_hole_test1.obj")
    assert mesh.holes.any()
    mesh, _ = ccjax.load_obj(DATA / "catmark_cube_corner3.obj")
    assert np.count_nonzero(mesh.vertex_sharpness) >= 1


def test_boundary_keyword_overrides_the_file():
    mesh, _ = ccjax.load_obj(DATA / "catmark_dart_edgecorner.obj", boundary="edge_only")
    assert mesh.boundary == "edge_only"
    with pytest.raises(ValueError, match="boundary must be one of"):
        ccjax.load_obj(DATA / "catmark_cube.obj", boundary="bogus")


def test_hierarchical_edits_are_ignored_with_a_warning():
    with pytest.warns(UserWarning, match="hierarchical edit tag 'vertexedit' ignored"):
        ccjax.load_obj(DATA / "catmark_square_hedit0.obj")


@pytest.mark.parametrize(
    "text, match",
    [
        ("v 0 0 0\nv 1 0\n", r":2: a vertex needs 3 coordinates"),
        ("v 0 0 0\nv a 0 0\n", r":2: vertex coordinates must be numbers"),
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 4\n", r":4: face vertex index 4 out of range"),
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2\n", r":4: a face needs at least 3 vertices"),
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 x 3\n", r":4: bad face vertex 'x'"),
        ("v 0 0 0\nt crease 2/1/0 0 1\n", r":2: tag declares 2 ints, 1 floats"),
        ("v 0 0 0\nt crease 3/1/0 0 1 2 1.0\n", r":2: crease needs vertex pairs"),
        ("v 0 0 0\nt interpolateboundary 1/0/0 7\n", r":2: interpolateboundary takes one int"),
        ("v 0 0 0\nt wobble 0/0/0\n", r":2: unknown tag 'wobble'"),
        ("v 0 0 0\nq 1 2 3\n", r":2: unknown OBJ record 'q'"),
        ("v 0 0 0\nt crease -2/1/0 0 1 2\n", r":2: tag counts must be three non-negative integers"),
        ("v 0 0 0\nt hole -1/0/0 0 5\n", r":2: tag counts must be three non-negative integers"),
        ("v 0 0 0\nt crease 2/1/0 0 99999999999999999999 2\n", r":2: tag integers must fit in 64 bits"),
        ("v 0 0 0\nt hole 1/0\n", r":2: tag counts must be three"),
        ("v 0 0 0\nt crease \u00b2/1/0 0 1 2\n", r":2: tag counts must be three"),  # was int('²'): ValueError
    ],
)
def test_malformed_lines_name_the_line(tmp_path, text, match):
    with pytest.raises(ccjax.ObjParseError, match=match):
        ccjax.load_obj(_write(tmp_path, text))


def test_nan_coordinates_and_empty_files(tmp_path):
    with pytest.raises(ccjax.InputError, match=r"NaN or Inf coordinates at vertices \[1\]"):
        ccjax.load_obj(_write(tmp_path, "v 0 0 0\nv nan 0 0\nv 1 1 0\nf 1 2 3\n"))
    with pytest.raises(ccjax.TopologyError, match="EMPTY_MESH"):
        ccjax.load_obj(_write(tmp_path, "v 0 0 0\n"))
    with pytest.raises(FileNotFoundError):
        ccjax.load_obj(tmp_path / "missing.obj")


def test_crease_on_missing_edge_in_a_file(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\nt crease 2/1/0 0 2 1.0\n"
    with pytest.raises(ccjax.TopologyError, match=r"BAD_TAG.*\(0, 2\)"):
        ccjax.load_obj(_write(tmp_path, text))


def test_save_and_load_round_trip_keeps_topology_tags_and_positions(tmp_path):
    for name in ["cube_creases1", "nonquads", "dart_edgecorner", "hole_test1", "chaikin1", "smoothtris1"]:
        path = DATA / f"catmark_{name}.obj"
        mesh, positions = ccjax.load_obj(path)
        out = tmp_path / f"{name}.obj"
        ccjax.save_obj(out, mesh, positions)
        again, positions2 = ccjax.load_obj(out)
        assert again.faces_list() == mesh.faces_list()
        np.testing.assert_allclose(positions2, positions, rtol=1e-8)
        np.testing.assert_allclose(again.edge_sharpness, mesh.edge_sharpness)
        np.testing.assert_allclose(again.vertex_sharpness, mesh.vertex_sharpness)
        np.testing.assert_array_equal(again.holes, mesh.holes)
        assert (again.boundary, again.crease_method, again.triangle_rule) == (
            mesh.boundary, mesh.crease_method, mesh.triangle_rule)


def test_bad_tag_values_name_the_tag_lines(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\nt hole 1/0/0 5\n"
    with pytest.raises(ccjax.TopologyError, match=r"tags on lines 6\): hole names face indices outside"):
        ccjax.load_obj(_write(tmp_path, text))


def test_byte_order_marks_and_trailing_comments(tmp_path):
    text = "v 0 0 0 # origin\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4 # the quad\n#t crease 2/1/0 0 1 5\n"
    path = tmp_path / "bom.obj"
    path.write_bytes("\ufeff".encode() + text.replace("\n", "\r\n").encode())  # was "unknown OBJ record"
    mesh, positions = ccjax.load_obj(path)
    assert mesh.faces_list() == [[0, 1, 2, 3]] and not mesh.has_tags and positions.shape == (4, 3)


def test_save_obj_checks_positions_before_writing(tmp_path):
    mesh, positions = shape("cube")
    path = tmp_path / "out.obj"
    bad = positions.copy()
    bad[5, 0] = np.nan
    for positions_, match in [(bad, "NaN or Inf at 1 vertex/vertices: 5"), (positions.astype(str), "real numeric"),
                              (positions[:, :2], r"shape \(8, 3\)")]:
        with pytest.raises(ccjax.InputError, match=match):
            ccjax.save_obj(path, mesh, positions_)  # NaN was written (an unreadable file), text a bare ValueError
        assert not path.exists()
