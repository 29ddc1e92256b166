"""`fit_scan`: cage from a scan, coarse-to-fine fit, metrics with holes apart, progress lines; bad input."""

import numpy as np
import pytest
import trimesh

import ccjax
from ccjax._fit.cage_from_scan import cage_topology


def holed_sphere():
    """An icosphere with a cap cut off (a hole of about 7% of the area, like the bunny's base)."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    sphere.update_faces(sphere.triangles_center[:, 2] > -0.85)
    sphere.remove_unreferenced_vertices()
    return sphere


@pytest.mark.slow  # two fits (~20 s); coarse to fine is not the default
def test_coarse_to_fine_fit_of_a_scan_with_a_hole():
    scan = holed_sphere()
    lines = []
    result = ccjax.fit_scan(scan, 96, refinements=1, max_steps=6, progress=lines.append)
    coarse, fine = result.stages
    assert (coarse.n_faces, fine.n_faces) == (result.initial_mesh.n_faces, result.mesh.n_faces)
    assert fine.n_faces == 4 * coarse.n_faces and result.positions.shape == (result.mesh.n_vertices, 3)
    assert cage_topology(result.mesh) == {"components": 1, "boundary_loops": 0, "genus": 0}  # hole closed
    # The refined fit starts on the coarse limit surface, so it can only get closer.
    assert fine.rms <= coarse.rms * 1.01
    distance = result.surface_distance
    assert distance.relative()["to_surface_rms"] < 0.01 and distance.relative()["to_target_rms"] < 0.01
    # The cap over the hole is reported apart: about its share of the area, farther from the scan.
    assert 0.02 < distance.over_holes_area < 0.15
    assert distance.over_holes_max > distance.to_target_max
    # (The polish of a refined cage may be undone: "kept the fit before the polish", when it takes it farther away.)
    assert [line.split(":")[0] for line in lines if not line.startswith("kept")] == [
        "surface", "cage", "fit 1/2", "fit 2/2", "polish", "refit 1/1", "polish", "metrics"]
    assert set(result.timings) == {"load", "cage", "fit", "metrics", "total"}
    assert result.compile_time <= result.timings["fit"] and result.n_iterations == sum(s.n_iterations for s in
                                                                                       result.stages)


@pytest.mark.slow
def test_open_scans_fit_with_open_cages():
    """A sheet (a range image) stays open; with `close_holes=False` the cage keeps the scan's hole; a cage given is
    fitted as it is."""
    t = np.linspace(-1.0, 1.0, 30)
    x, y = np.meshgrid(t, t, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), 0.2 * np.sin(2 * x).ravel()], 1)
    mesh, positions = ccjax.cage_from_scan(_sheet(points), 64)
    result = ccjax.fit_scan(points, cage=(mesh, positions), max_steps=4, metrics=False, progress=False)
    assert result.mesh is mesh and result.surface_distance is None
    assert cage_topology(result.mesh)["boundary_loops"] == 1
    assert result.rms < 0.01 * result.diagonal
    kept = ccjax.fit_scan(holed_sphere(), 96, close_holes=False, max_steps=4, progress=False)
    assert cage_topology(kept.mesh) == {"components": 1, "boundary_loops": 1, "genus": 0}
    assert kept.surface_distance.over_holes_area == 0.0 and kept.surface_distance.relative()["rms"] < 0.01


def _sheet(points):
    n = int(round(np.sqrt(len(points))))
    index = np.arange(n * n).reshape(n, n)
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return trimesh.Trimesh(points, faces, process=True)


def torus():
    return trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=48, minor_sections=24)


@pytest.mark.parametrize(
    "scan, options, message",
    [
        (np.zeros((0, 3)), {}, "no points"),
        (np.ones((3, 3)) * [[0.0], [1.0], [2.0]], {}, "at least 4 points"),
        (np.ones((50, 3)), {}, "coincide"),
        (np.where(np.arange(300)[:, None] == 17, np.nan, np.random.default_rng(0).normal(size=(300, 3))), {},
         "NaN"),
        (torus(), {"n_faces": 8}, "too small for a scan of genus 1"),
        (trimesh.creation.icosphere(subdivisions=2), {"n_faces": 40, "refinements": 2}, "fewer refinements"),
        (trimesh.creation.icosphere(subdivisions=2), {"refinements": -1}, "refinements"),
        (trimesh.creation.icosphere(subdivisions=2), {"max_hole": 1.5}, "max_hole"),
        (trimesh.creation.icosphere(subdivisions=2), {"max_points": 2}, "max_points"),
        (trimesh.creation.icosphere(subdivisions=2), {"polish": -1}, "polish"),
        (trimesh.creation.icosphere(subdivisions=2), {"refits": 1.5}, "refits"),
    ],
)
def test_bad_input_gets_an_input_error_before_any_fit(scan, options, message):
    with pytest.raises(ccjax.InputError, match=message):
        ccjax.fit_scan(scan, progress=False, **options)


def test_a_bundled_scan_is_accepted_by_name():
    points, surface = ccjax.bundled_scan("nefertiti")
    assert 10_000 <= len(points) <= 40_000 and surface is not None and surface.is_watertight
    with pytest.raises(ccjax.InputError, match="n_faces"):
        ccjax.fit_scan("nefertiti", 2, progress=False)


@pytest.mark.slow
def test_a_sparse_scan_mesh_is_fitted_to_samples_of_its_triangles_too():
    scan = trimesh.creation.icosphere(subdivisions=1)  # 42 vertices: fewer than 5 per face of a 24-face cage
    result = ccjax.fit_scan(scan, 24, max_steps=1, metrics=False, progress=False)
    assert len(result.distances) == 10 * result.mesh.n_faces


@pytest.mark.slow  # a fit, 8-12 s on 2 shared cores
def test_a_scan_of_several_components_gets_a_cage_per_component(monkeypatch):
    """Two spheres apart are fitted as one cage of two components; a speck under 2% of the area is dropped with
    a warning, and its points are not fitted (but measured), nor its triangles given to the surface -> scan
    term."""
    import ccjax._scan_fit as scan_fit

    fit_cage, scans = scan_fit._fit_cage, []

    def recording_fit(*args):
        scans.append(args[-1])
        return fit_cage(*args)

    monkeypatch.setattr(scan_fit, "_fit_cage", recording_fit)
    a = trimesh.creation.icosphere(subdivisions=3)
    b = trimesh.creation.icosphere(subdivisions=3).apply_translation([3.0, 0.0, 0.0])
    speck = trimesh.creation.icosphere(subdivisions=1, radius=0.18).apply_translation([0.0, 3.0, 0.0])  # 1.6%
    scan = trimesh.util.concatenate([a, b, speck])
    with pytest.warns(UserWarning, match="connected components"):
        result = ccjax.fit_scan(scan, 120, max_steps=3, refits=0, metrics=False, progress=False)
    assert scans and all(len(s.faces) == len(a.faces) + len(b.faces) for s in scans)
    assert cage_topology(result.mesh) == {"components": 2, "boundary_loops": 0, "genus": 0}
    centres = result.positions[:, 0] > 1.5
    assert 0.3 < centres.mean() < 0.7  # about half the cage on each sphere
    assert (result.positions[:, 1] < 1.5).all()  # the speck's points are not fitted
    # (`result.surface_distance` measures the whole scan, the speck included.)
    spheres = np.concatenate([a.vertices, b.vertices])
    distance = ccjax.surface_distance(result.mesh, result.positions, spheres, trimesh.util.concatenate([a, b]))
    assert distance.relative()["to_target_rms"] < 0.005 and distance.relative()["to_surface_rms"] < 0.005


@pytest.mark.slow  # a fit, 8-12 s on 2 shared cores
def test_a_non_manifold_scan_mesh_is_repaired_and_fitted():
    """A fin on an edge of a sphere (three faces on one edge) and a second sphere touching it at one vertex: the
    faces on the non-manifold edge and around the vertex are dropped, the gaps closed like holes, and the fit
    follows the two spheres."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    top = int(np.argmax(v[:, 2]))
    # The second sphere shares the first's top vertex (a bowtie vertex).
    other = v * [1.0, 1.0, -1.0] + [0.0, 0.0, 2.0 * v[top, 2]]
    bottom = int(np.argmin(other[:, 2]))
    renumber = np.arange(len(v)) + len(v)
    renumber[bottom] = top
    faces = np.concatenate([f, renumber[f[:, ::-1]]])
    vertices = np.concatenate([v, other])
    # A fin: a third face on the first edge of face 0.
    fin_apex = len(vertices)
    vertices = np.concatenate([vertices, [v[f[0]].mean(axis=0) * 1.5]])
    faces = np.concatenate([faces, [[f[0, 0], f[0, 1], fin_apex]]])
    with pytest.raises(ccjax.TopologyError):
        ccjax.Mesh(faces, len(vertices))  # the scan itself is not a valid mesh
    result = ccjax.fit_scan(trimesh.Trimesh(vertices, faces, process=False), 120, max_steps=3, refits=0,
                            progress=False)
    assert cage_topology(result.mesh) == {"components": 2, "boundary_loops": 0, "genus": 0}
    distance = result.surface_distance.relative()
    assert distance["to_surface_rms"] < 0.005 and distance["to_target_rms"] < 0.005


@pytest.mark.slow  # two short fits (~20 s)
def test_a_scan_mesh_is_fitted_with_the_term_onto_its_triangles(monkeypatch):
    """A scan mesh, the method named: its fits get the surface -> scan term of weight `MESH_COVERAGE`, onto the
    scan's own triangles (the scan, not its hole-filled surface); a method given as such is left as it is."""
    import ccjax._scan_fit as scan_fit

    fit_cage, calls = scan_fit._fit_cage, []

    def recording_fit(mesh, positions, targets, method, *args):
        calls.append((method, args[-1]))
        return fit_cage(mesh, positions, targets, method, *args)

    monkeypatch.setattr(scan_fit, "_fit_cage", recording_fit)
    scan = holed_sphere()
    result = ccjax.fit_scan(scan, cage=ccjax.sphere_cage(3), max_steps=2, polish=0, progress=False)
    assert calls and all(isinstance(m, ccjax.Lifted) and m.coverage == scan_fit.MESH_COVERAGE and triangles is scan
                         for m, triangles in calls)
    assert result.surface_distance.relative()["to_surface_rms"] < 0.02
    calls.clear()
    ccjax.fit_scan(scan, cage=ccjax.sphere_cage(3), method=ccjax.Lifted(), max_steps=1, polish=0, progress=False)
    assert calls and all(m.coverage == 0 for m, _ in calls)


@pytest.mark.slow  # a fit (~10 s)
def test_a_polish_that_takes_the_surface_away_from_the_scan_is_not_kept(monkeypatch):
    """The polished cage is kept only if it is no farther from the scan than the fit before it."""
    import ccjax._scan_fit as scan_fit

    polish = scan_fit.fit_limit_to_surface
    monkeypatch.setattr(scan_fit, "fit_limit_to_surface",
                        lambda mesh, positions, *a, **k: polish(mesh, positions, *a, **k) * 1.05)  # 5% too large
    lines = []
    result = ccjax.fit_scan(holed_sphere(), cage=ccjax.sphere_cage(4), max_steps=3, refits=0, progress=lines.append)
    assert any(line.startswith("kept the fit before the polish") for line in lines)
    assert result.surface_distance.relative()["rms"] < 0.01  # the fit's, not the 5% larger surface's
    assert result.n_iterations == sum(stage.n_iterations for stage in result.stages)


@pytest.mark.slow  # a reconstruction and a fit (~13 s)
def test_the_polish_of_a_point_cloud_places_on_its_points(monkeypatch):
    """A bare point cloud: the fit has the surface -> scan term, the polish gets the points (not only their
    reconstruction), and the guard's line names the scan -> surface distances when it keeps the fit."""
    import ccjax._scan_fit as scan_fit

    polish, given = scan_fit.fit_limit_to_surface, []

    def recording(mesh, positions, *args, **kwargs):
        given.append(kwargs.get("points"))
        return polish(mesh, positions, *args, **kwargs) * 1.05  # 5% too large: the guard must undo it

    fit_cage, methods = scan_fit._fit_cage, []

    def recording_fit(mesh, positions, targets, method, *args):
        methods.append(method)
        return fit_cage(mesh, positions, targets, method, *args)

    monkeypatch.setattr(scan_fit, "fit_limit_to_surface", recording)
    monkeypatch.setattr(scan_fit, "_fit_cage", recording_fit)
    points = ccjax.sample_surface(trimesh.creation.icosphere(subdivisions=4), 3000)
    lines = []
    result = ccjax.fit_scan(points, 60, max_steps=3, refits=0, progress=lines.append)
    assert len(given) == 1 and given[0] is not None and np.allclose(np.sort(given[0], 0), np.sort(points, 0))
    # A point cloud's fit, the method named, gets the surface -> scan term (to its points: there are no triangles).
    assert methods and all(isinstance(m, ccjax.Lifted) and m.coverage == scan_fit.CLOUD_COVERAGE for m in methods)
    assert any(line.startswith("kept the fit before the polish (scan -> surface") for line in lines)
    assert result.surface_distance.relative()["to_surface_rms"] < 0.01


def test_the_polish_is_kept_when_it_trades_a_little_rms_for_a_lower_max():
    """`polish_kept`: RMS up to 5% higher and max up to 1.25x are accepted, either beyond is not."""
    from ccjax._fit.metrics import SurfaceDistance
    from ccjax._scan_fit import POLISH_MAX_SLACK, POLISH_RMS_SLACK, polish_kept

    def distance(rms, largest):
        return SurfaceDistance(rms, largest, rms, largest, 100.0)

    fit = distance(0.0408, 0.476)
    assert polish_kept(fit, distance(0.0411, 0.443))  # Nefertiti: +0.7% RMS, max 7% lower
    assert polish_kept(fit, distance(0.0408 * POLISH_RMS_SLACK, 0.476 * POLISH_MAX_SLACK))
    assert not polish_kept(fit, distance(0.0408 * POLISH_RMS_SLACK * 1.001, 0.3))
    assert not polish_kept(fit, distance(0.03, 0.476 * POLISH_MAX_SLACK * 1.001))


def test_for_a_point_cloud_the_polish_is_judged_by_the_scan_to_surface_distances():
    """`polish_kept(scan_only=True)`: a point cloud's surface -> scan distances (to the nearest point, biased by the
    spacing) hide a polish that moved the surface off the points (Nefertiti's vertices: 0.060% -> 0.071% scan ->
    surface RMS, symmetric to the points nearly unchanged)."""
    from ccjax._fit.metrics import SurfaceDistance
    from ccjax._scan_fit import polish_kept

    before = SurfaceDistance(0.060, 0.65, 0.30, 1.3, 100.0)
    polished = SurfaceDistance(0.071, 0.80, 0.29, 1.2, 100.0)
    assert polished.rms <= before.rms and polish_kept(before, polished)  # symmetric: looks no worse
    assert not polish_kept(before, polished, scan_only=True)
    assert polish_kept(before, SurfaceDistance(0.061, 0.70, 0.40, 2.0, 100.0), scan_only=True)


@pytest.mark.slow  # three short fits (~20 s)
def test_two_cages_race_and_only_the_closer_is_fitted_on(monkeypatch):
    """When `cage_choices` gives two cages, both are fitted `RACE_STEPS` iterations and the closer one (here the
    second: a cube cannot follow a sphere as a 96-face cage can) is fitted on from where it got to; the result
    counts its iterations and compile time in one stage."""
    import ccjax._scan_fit as scan_fit

    cube, finer = ccjax.sphere_cage(1), ccjax.sphere_cage(4)
    monkeypatch.setattr(scan_fit, "cage_choices", lambda surface, n_faces, *a, **k: [cube, finer])
    lines = []
    result = ccjax.fit_scan(holed_sphere(), 96, max_steps=scan_fit.RACE_STEPS + 3, polish=0, progress=lines.append)
    names = [line.split(":")[0] for line in lines]
    assert names[:4] == ["surface", "cage", "race", "race"] and names[5:] == ["fit 1/1", "metrics"]
    assert lines[4].startswith(f"kept the second cage (symmetric RMS after {scan_fit.RACE_STEPS} iterations")
    assert result.mesh is finer[0] and len(result.stages) == 1
    stage = result.stages[0]
    assert scan_fit.RACE_STEPS < stage.n_iterations <= scan_fit.RACE_STEPS + 3
    assert result.n_iterations == stage.n_iterations == len(result.history.rms) - 2  # two starts recorded
    assert result.surface_distance.relative()["rms"] < 0.01
