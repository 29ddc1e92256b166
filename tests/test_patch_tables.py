"""Exact patch tables on every cage refinement accepts (`ccjax._limit.patch_tables`, evaluated on the host by
`ccjax._limit.stencils`, the numpy twin of the device kernel): dyadic points equal the refined vertices pushed
to the limit (an independent route: `limit_masks`, which refines semi-sharp vertices locally until their rules
are stationary, and uses eigenvectors at darts and valence-2 vertices), infinitely sharp creases are cubic
B-splines, normals are continuous across semi-sharp creases, derivatives equal finite differences."""

import pathlib
import warnings

import numpy as np
import pytest
from helpers import DATA, diagonal, shape, torus

import ccjax
from ccjax import TopologyError
from ccjax._limit.masks import limit_masks
from ccjax._limit.patch_tables import patch_tables
from ccjax._limit.stencils import limit_stencils, locate
from ccjax._ptex import PtexCharts


def _tagged_shapes() -> list[str]:
    """OpenSubdiv shapes refinement accepts with a crease, corner, hole, dart, valence-2 vertex, or a
    non-default option (Chaikin, smooth triangles, boundary "none")."""
    names = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # hierarchical edit tags
        for path in sorted(pathlib.Path(DATA).glob("catmark_*.obj")):
            name = path.stem.removeprefix("catmark_")
            try:
                mesh = shape(name)[0]
            except TopologyError:
                continue
            valence2 = (~mesh.is_boundary_vertex & (mesh.vertex_n_faces == 2)).any()
            options = (mesh.crease_method, mesh.triangle_rule, mesh.boundary) != ("uniform", "catmark", "edge_only")
            if mesh.has_tags or valence2 or (options and mesh.boundary != "edge_and_corner") or name in (
                "dart_edgecorner", "smoothtris1"
            ):
                names.append(name)
    return names


TAGGED = _tagged_shapes()
BIG = {"bishop", "car", "pawn", "rook"}  # thousands of crease edges of sharpness 6 to 7.9


def _dyadic_errors(name: str, levels) -> list[float]:
    """Per level, the largest distance (relative to the diagonal) between the surface at the dyadic points of
    the level's vertices and those vertices pushed to the limit by their masks."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mesh, x = shape(name)
    tables = patch_tables(mesh)
    charts = PtexCharts(mesh)
    errors = []
    for level in levels:
        vertex, chart, u, v = charts.vertex_charts(level)
        h = ccjax.hierarchy(mesh, level)
        expected = (limit_masks(h.mesh)[0] @ (h.composite() @ x))[vertex]
        got = limit_stencils(tables, chart, u, v)[0] @ x
        errors.append(float(np.abs(got - expected).max()) / diagonal(x))
    return errors


def test_the_sweep_covers_every_kind_of_tag():
    assert REPRESENTATIVE <= set(TAGGED)
    assert {"chaikin1", "edgenone", "hole_test2", "dart_edgeonly", "val2_interior", "smoothtris1", "cube_corner4",
            "cubes_infsharp", "gregory_test7"} <= set(TAGGED)
    assert len(TAGGED) >= 40


# One shape per kind of tag in the default run; the rest of the sweep is slow.
REPRESENTATIVE = {"cube_corner4", "cubes_infsharp", "cubes_semisharp", "chaikin1", "dart_edgeonly", "hole_test2",
                  "val2_interior", "smoothtris1", "edgenone", "gregory_test7", "inf_crease1", "tent_creases1"}


@pytest.mark.parametrize("name", [n if n in REPRESENTATIVE else pytest.param(n, marks=pytest.mark.slow)
                                  for n in TAGGED if n not in BIG])
def test_dyadic_points_equal_the_refined_vertices_pushed_to_the_limit(name):
    """Levels 1-4 in float64, to 1e-6 of the bounding box diagonal (observed: below 1e-14)."""
    assert max(_dyadic_errors(name, (1, 2, 3, 4))) < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(BIG))
def test_dyadic_points_on_the_big_creased_shapes(name):
    assert max(_dyadic_errors(name, (1, 2, 3, 4))) < 1e-6


def _creased_torus(sharpness: float, n: int = 8, m: int = 6):
    """A torus with a crease of `sharpness` along the loop of vertices `(i, 0)`: `(mesh, x)`."""
    faces, x = torus(n, m)
    loop = [(i * m, ((i + 1) % n) * m) for i in range(n)]
    return ccjax.Mesh(faces, edge_sharpness={pair: sharpness for pair in loop}), x


def test_an_infinitely_sharp_crease_is_the_cubic_bspline_of_its_vertices():
    """The limit curve of a closed crease loop is the periodic uniform cubic B-spline of the loop's vertices,
    seen from the faces on both sides."""
    n, m = 8, 6
    mesh, x = _creased_torus(10.0, n, m)
    tables = patch_tables(mesh)
    t = np.linspace(0.0, 1.0, 7)
    i = np.repeat(np.arange(n), len(t))
    tt = np.tile(t, n)
    above = limit_stencils(tables, i * m, tt, 0.0 * tt)[0] @ x  # faces (i, 0), side v = 0
    below = limit_stencils(tables, i * m + m - 1, tt, 1.0 + 0.0 * tt)[0] @ x  # faces (i, m - 1), side v = 1
    loop = x[np.arange(n) * m]
    basis = np.stack([(1 - tt) ** 3, 3 * tt**3 - 6 * tt**2 + 4, -3 * tt**3 + 3 * tt**2 + 3 * tt + 1, tt**3], 1) / 6
    expected = sum(basis[:, [k]] * loop[(i - 1 + k) % n] for k in range(4))
    np.testing.assert_allclose(above, expected, atol=1e-13)
    np.testing.assert_allclose(below, expected, atol=1e-13)


def _normals_across_the_crease(sharpness: float):
    n, m = 8, 6
    mesh, x = _creased_torus(sharpness, n, m)
    tables = patch_tables(mesh)
    t = np.linspace(0.05, 0.95, 5)
    i = np.repeat(np.arange(n), len(t))
    tt = np.tile(t, n)
    normals = []
    for chart, v in ((i * m, 0.0), (i * m + m - 1, 1.0)):
        _, du, dv = (s @ x for s in limit_stencils(tables, chart, tt, v + 0.0 * tt, 1))
        c = np.cross(du, dv)
        normals.append(c / np.linalg.norm(c, axis=1, keepdims=True))
    return np.linalg.norm(normals[0] - normals[1], axis=1).max()


def test_normals_are_continuous_across_a_semi_sharp_crease_and_not_across_an_infinite_one():
    assert _normals_across_the_crease(2.5) < 1e-12
    assert _normals_across_the_crease(10.0) > 0.1


@pytest.mark.parametrize("name", ["cubes_semisharp", "chaikin1", "dart_edgeonly", "hole_test2", "val2_interior"])
def test_derivatives_agree_with_finite_differences_in_regular_patches(name):
    mesh, x = shape(name)
    tables = patch_tables(mesh)
    rng = np.random.default_rng(5)
    chart = rng.integers(0, mesh.n_ptex_faces, 2000)
    u, v = rng.uniform(0.01, 0.99, 2000), rng.uniform(0.01, 0.99, 2000)
    h = 1e-5
    patch = locate(tables, chart, u, v)[0]
    same = np.ones(len(chart), bool)
    for du, dv in ((h, 0), (-h, 0), (0, h), (0, -h)):
        same &= locate(tables, chart, u + du, v + dv)[0] == patch
    keep = (patch < tables.n_regular) & same  # inside one regular patch (irregular vertices excluded)
    chart, u, v = chart[keep], u[keep], v[keep]
    assert len(chart) > 500
    p, pu, pv, puu, puv, pvv = (s @ x for s in limit_stencils(tables, chart, u, v, 2))
    at = lambda du, dv: [s @ x for s in limit_stencils(tables, chart, u + du, v + dv, 1)]
    (a, au, av), (b, bu, bv) = at(h, 0.0), at(-h, 0.0)
    (c, cu, cv), (d, du_, dv_) = at(0.0, h), at(0.0, -h)
    scale = np.abs(pu).max()
    np.testing.assert_allclose((a - b) / (2 * h), pu, atol=1e-7 * scale)
    np.testing.assert_allclose((c - d) / (2 * h), pv, atol=1e-7 * scale)
    scale2 = np.abs(puu).max() + np.abs(pvv).max()
    np.testing.assert_allclose((au - bu) / (2 * h), puu, atol=1e-6 * scale2)
    np.testing.assert_allclose((cv - dv_) / (2 * h), pvv, atol=1e-6 * scale2)
    np.testing.assert_allclose((av - bv) / (2 * h), puv, atol=1e-6 * scale2)


def test_semi_sharp_creases_are_refined_only_along_the_crease():
    """A sharpness-9 crease needs 9 levels; the patches follow the crease, they do not tile the charts at
    level 9 (which would be 4^9 = 262144 patches per chart)."""
    mesh, _ = shape("gregory_test7")
    tables = patch_tables(mesh)
    assert tables.levels >= 9 and tables.max_depth >= 9
    assert tables.n_patches < 50 * 4**4 * mesh.n_faces


def test_isolation_leaves_few_points_to_irregular_patches():
    mesh, _ = shape("spot")
    rng = np.random.default_rng(0)
    chart = rng.integers(0, mesh.n_ptex_faces, 20000)
    u, v = rng.random(20000), rng.random(20000)
    share = []
    for isolation in (0, 2):
        tables = patch_tables(mesh, isolation)
        share.append(np.mean(locate(tables, chart, u, v)[0] >= tables.n_regular))
    assert share[1] < share[0] / 8


def test_isolation_stops_at_the_face_cap_and_stays_exact(monkeypatch):
    """Past `ISOLATION_FACES` isolation stops (dense irregular corners): fewer patches, the same exact surface."""
    import ccjax._limit.patch_tables as tables_module

    mesh, x = shape("spot")
    full = patch_tables(mesh)
    monkeypatch.setattr(tables_module, "ISOLATION_FACES", 4 * 800)  # stop at the first level above 800 faces
    capped = patch_tables(mesh)
    assert capped.levels < full.levels and capped.n_patches < full.n_patches
    charts = PtexCharts(mesh)
    for level in (1, 3):
        vertex, chart, u, v = charts.vertex_charts(level)
        h = ccjax.hierarchy(mesh, level)
        expected = (limit_masks(h.mesh)[0] @ (h.composite() @ x))[vertex]
        got = limit_stencils(capped, chart, u, v)[0] @ x
        assert np.abs(got - expected).max() < 1e-9 * diagonal(x)
