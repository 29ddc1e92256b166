"""Agreement with OpenSubdiv (Blender 5.0.1's Subdivision Surface modifier), as point sets.

Fixtures come from `tests/reference/make_fixtures.py`; Blender orders vertices differently, so each stored
OpenSubdiv point must have one of ours within the tolerance, with equal vertex and face counts. This file
covers the tag-free fixtures (issue: core refinement); creased ones are in test_creases.py.
"""

import json

import numpy as np
import pytest

import ccjax
from helpers import DATA, FIXTURES, diagonal, point_set_distance, shape, subset_distance

TOLERANCE = 1e-5  # of the bounding-box diagonal
INDEX = json.loads((FIXTURES / "index.json").read_text())["fixtures"]
CRANE = {"spot", "blub", "bob"}
REJECTED = {"fan", "nonman_edge100", "nonman_verts", "val2_nonman", "gregory_test4"}


def _has_tags(name: str) -> bool:
    text = (DATA / f"catmark_{name}.obj").read_text() if name not in CRANE else ""
    return any(line.startswith(("t crease", "t corner", "t hole")) for line in text.splitlines())


SMOOTH = [
    f
    for f in INDEX
    if not f["limit"] and f["shape"] not in REJECTED and not (f["creases_applied"] and _has_tags(f["shape"]))
]


def _load(name: str, boundary: str):
    mesh, positions = shape(name, boundary=boundary)
    if name not in CRANE:
        mesh = mesh.with_tags(edge_sharpness=None, vertex_sharpness=None, holes=None)
    return mesh, positions


@pytest.mark.parametrize("fixture", SMOOTH, ids=[f["file"][:-4] for f in SMOOTH])
def test_refinement_matches_opensubdiv(fixture):
    reference = np.load(FIXTURES / fixture["file"])
    mesh, positions = _load(fixture["shape"], fixture["boundary"])
    refined_mesh, refined = ccjax.subdivide(mesh, positions, fixture["level"])
    assert refined_mesh.n_vertices == int(reference["n_points"])
    assert refined_mesh.n_faces == int(reference["n_faces"])
    scale = diagonal(refined)
    points = reference["points"]
    if len(points) == refined_mesh.n_vertices:
        assert point_set_distance(refined, points) <= TOLERANCE * scale
    else:
        assert subset_distance(points, refined) <= TOLERANCE * scale


def test_every_tag_free_shape_is_covered_in_both_boundary_modes():
    covered = {(f["shape"], f["boundary"]) for f in SMOOTH}
    for name in ["cube", "pyramid", "torus", "tent", "flap", "flap2", "quadstrips", "nonquads", "edgeonly",
                 "edgecorner", "gregory_test0", "gregory_test1", "gregory_test2", "gregory_test5", "gregory_test8"]:
        mesh, _ = shape(name)
        modes = ["edge_only", "edge_and_corner"] if mesh.is_boundary_edge.any() else ["edge_only"]
        for mode in modes:
            assert (name, mode) in covered, (name, mode)
    levels = {f["level"] for f in SMOOTH}
    assert levels == {1, 2, 3}


@pytest.mark.parametrize("name", sorted(REJECTED))
def test_non_manifold_reference_shapes_are_rejected_clearly(name):
    with pytest.raises(ccjax.TopologyError, match="NON_MANIFOLD|REPEATED|INCONSISTENT"):
        ccjax.load_obj(DATA / f"catmark_{name}.obj")


@pytest.mark.parametrize("name, levels", [("spot", 2), ("blub", 3), ("bob", 2)])
def test_crane_cages_reproduce_published_quad_meshes(name, levels):
    published = np.load(DATA / "crane_refined.npz")[f"{name}_points"]
    mesh, positions = shape(name)
    refined_mesh, refined = ccjax.subdivide(mesh, positions, levels)
    assert refined_mesh.n_vertices == len(published)
    assert point_set_distance(refined, published) <= TOLERANCE * diagonal(published)
