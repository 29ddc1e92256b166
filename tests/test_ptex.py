"""Ptex charts (`ccjax._ptex.PtexCharts`): frames of refined faces, chart lookups, vertices at dyadic points
and walking across chart boundaries."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import diagonal, shape

import ccjax
from ccjax._limit.masks import limit_masks
from ccjax._ptex import PtexCharts


@pytest.fixture(scope="module")
def spot():
    mesh, positions = shape("spot")
    return mesh, positions


@pytest.mark.parametrize("name", ["spot", "nonquads", "xord_boundary"])
def test_frames_tile_the_charts_and_lookups_invert_them(name):
    """At every level each chart is tiled once by its quads; `quad_at` and `to_local` invert `to_chart`."""
    mesh, _ = shape(name)
    charts = PtexCharts(mesh)
    rng = np.random.default_rng(0)
    for level in (1, 2, 3):
        frames = charts.frames(level)
        assert len(frames.chart) == ccjax.hierarchy(mesh, level).mesh.n_faces
        cells = frames.cells()
        key = np.stack([frames.chart, cells[:, 0], cells[:, 1]], axis=1)
        assert len(np.unique(key, axis=0)) == len(key)
        expected = np.where(mesh.face_sizes[charts.chart_face] == 4, 4**level, 4 ** (level - 1))
        np.testing.assert_array_equal(np.bincount(frames.chart, minlength=charts.n_charts), expected)
        quad = np.arange(len(frames.chart))
        st = rng.uniform(0.01, 0.99, (len(quad), 2))
        uv = frames.to_chart(quad, st)
        np.testing.assert_array_equal(charts.quad_at(frames.chart, uv, level), quad)
        np.testing.assert_allclose(frames.to_local(quad, uv), st, atol=1e-14)


@pytest.mark.parametrize("name", ["spot", "nonquads", "pole8"])
def test_nearest_vertex_at_dyadic_points_is_the_vertex_there(name):
    mesh, _ = shape(name)
    charts = PtexCharts(mesh)
    for level in (1, 2):
        vertex, chart, u, v = charts.vertex_charts(level)
        fine = ccjax.hierarchy(mesh, level).mesh
        np.testing.assert_array_equal(np.unique(vertex), np.flatnonzero(fine.vertex_n_faces > 0))
        np.testing.assert_array_equal(charts.nearest_vertex(chart, np.stack([u, v], axis=1), level), vertex)


def test_refined_quad_frames_match_the_evaluator(spot):
    """Corners of every level-2 quad, mapped to chart coordinates by its frame and evaluated exactly, are the
    limit positions of that quad's vertices (so frames follow the evaluator's Ptex convention, n-gons too)."""
    mesh, positions = spot
    charts = PtexCharts(mesh)
    frames = charts.frames(2)
    n_quads = len(frames.chart)
    corner_st = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    quad = np.repeat(np.arange(n_quads), 4)
    uv = frames.to_chart(quad, np.tile(corner_st, (n_quads, 1)))
    np.testing.assert_array_equal(uv.reshape(-1, 4, 2), frames.corners())
    evaluator = ccjax.LimitEvaluator(mesh)
    with jax.enable_x64(True):
        got = np.asarray(evaluator(jnp.asarray(positions), frames.chart[quad], uv[:, 0], uv[:, 1]))
    refined_mesh, refined = ccjax.subdivide(mesh, positions, 2)
    expected = (limit_masks(refined_mesh)[0] @ refined)[refined_mesh.face_verts]
    assert np.abs(got - expected).max() < 1e-7 * diagonal(positions)  # exact up to the EV tables


def test_walk_is_continuous_across_chart_boundaries(spot):
    """A point just outside its chart walks to a chart point whose surface position is the boundary's."""
    mesh, positions = spot
    charts = PtexCharts(mesh)
    rng = np.random.default_rng(0)
    n = 4000
    chart = rng.integers(0, mesh.n_ptex_faces, n)
    uv = rng.random((n, 2))
    side = rng.integers(0, 4, n)
    eps = 1e-4
    uv[side == 0, 1] = -eps
    uv[side == 1, 0] = 1 + eps
    uv[side == 2, 1] = 1 + eps
    uv[side == 3, 0] = -eps
    walked_chart, walked_uv = charts.walk(chart, uv)
    assert np.all((walked_uv >= 0) & (walked_uv <= 1))
    assert np.all(walked_chart != chart)  # closed mesh: every side has a neighbour
    evaluator = ccjax.LimitEvaluator(mesh)
    with jax.enable_x64(True):
        p = jnp.asarray(positions)
        at_edge = np.asarray(evaluator(p, chart, *np.clip(uv, 0, 1).T))
        after = np.asarray(evaluator(p, walked_chart, *walked_uv.T))
    assert np.linalg.norm(at_edge - after, axis=1).max() < 20 * eps * diagonal(positions)


def test_walk_leaves_inside_points_alone_and_crosses_several_charts(spot):
    mesh, _ = spot
    charts = PtexCharts(mesh)
    chart = np.arange(mesh.n_ptex_faces)
    uv = np.full((len(chart), 2), 0.3)
    same_chart, same_uv = charts.walk(chart, uv)
    assert np.array_equal(same_chart, chart) and np.array_equal(same_uv, uv)
    far_chart, far_uv = charts.walk(chart, uv + np.array([2.6, 0.0]))
    assert np.all((far_uv >= 0) & (far_uv <= 1)) and np.mean(far_chart != chart) > 0.9


def test_walk_clamps_at_boundaries_and_given_meshes_change_nothing():
    mesh, _ = shape("xord_boundary")
    charts = PtexCharts(mesh)
    given = PtexCharts(mesh, refined=ccjax.hierarchy(mesh, 2).meshes[1:])
    start = np.full((charts.n_charts, 2), -1.2)
    chart, uv = charts.walk(np.arange(charts.n_charts), start)
    assert np.all((uv >= 0) & (uv <= 1))
    again = charts.walk(chart, uv)
    assert np.array_equal(again[0], chart) and np.array_equal(again[1], uv)
    for a, b in zip(given.walk(np.arange(charts.n_charts), start), (chart, uv)):
        np.testing.assert_array_equal(a, b)
    vertex, c, u, v = charts.vertex_charts(2)
    np.testing.assert_array_equal(given.nearest_vertex(c, np.stack([u, v], axis=1), 2), vertex)
    with pytest.raises(ValueError, match="level 1 on"):
        charts.quad_at(chart, uv, 0)
    with pytest.raises(ValueError, match="non-negative"):
        charts.frames(-1)
