"""Starting cages from scans: the candidate pipelines of `cage_from_scan`, measured on the four scans.

For the Stanford bunny (holes in the base), the armadillo, Nefertiti and Demosthenes (open at the neck)
(`../shared/data/scans/`), at about 500, 1,000 and 2,000 cage vertices, each candidate builds a cage from the
same cleaned and hole-filled scan surface, and the table gives: build time, vertices, faces, fraction of
quads, fraction of interior vertices of valence 4 and the largest valence, whether `Mesh` validates it with
the scan's genus and boundary loops, and the distance of the cage's *limit surface* to the scan
(`ccjax.surface_distance`, relative to the bounding-box diagonal): scan -> surface RMS and max over the
scan's vertices, surface -> scan RMS and max to the hole-filled scan (a web between nearby parts, such as
the bunny's ears, shows as a large surface -> scan max). Candidates:

- `im`: Instant Meshes (`pynanoinstantmeshes`) pure quads, vertices left where the remesher puts them (on
  the scan); `im+limit`: the same, then the limit placement (the default of `cage_from_scan`);
- `quadriflow`: QuadriFlow (`pyQuadriFlow`, if installed), vertices on the scan, then `+limit`;
- `qem`: quadric decimation (`fast-simplification`) to the same number of vertices: a triangle cage;
  `qem+limit`; `qem-quads+limit`: decimation to 1/6 of the vertices, then one Catmull-Clark split (each
  triangle becomes three quads);
- `points`: the scan's vertices as a bare point cloud (Poisson reconstruction through `gpytoolbox`), then
  `im+limit`; distances to the true scan.

A second table times QEM decimation alone: `fast-simplification` against `pyfqmr` and trimesh's own. A third
runs the whole `cage_from_scan` on open scans (Demosthenes as a mesh and as points, the range image
`bun000.ply`), with and without `close_holes`.

    python benchmarks/bench_cages.py                       # all scans, 500 / 1,000 / 2,000 vertices
    python benchmarks/bench_cages.py --scans bunny --sizes 1000

The machine's load (`os.getloadavg`) is printed before and after: timings on a shared machine are noisy.
"""

import argparse
import os
import pathlib
import platform
import time
import warnings

import numpy as np
import scipy
import trimesh

from _common import SCANS, print_table

import ccjax
from ccjax._fit import cage_from_scan as cages

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "scans"
RANGE_IMAGE = "stanford_bunny/range_scans/bun000.ply"


def versions() -> str:
    names = ["pynanoinstantmeshes", "fast-simplification", "pyfqmr", "gpytoolbox", "pyQuadriFlow"]
    from importlib import metadata

    found = []
    for name in names:
        try:
            found.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            found.append(f"{name} missing")
    return ", ".join(found)


def quadriflow_cage(surface, n_vertices):
    """QuadriFlow through pyQuadriFlow (its ctypes wrapper converts arrays with Python loops)."""
    from pyQuadriFlow.pyQuadriFlow import pyquadriflow

    out = pyquadriflow(int(n_vertices), 0, np.asarray(surface.vertices).tolist(), np.asarray(surface.faces).tolist(),
                       False, False, False, False, False)
    return np.asarray(out["vertices"], np.float64), np.asarray(out["faces"], np.int64)


def describe(mesh, positions, expected, points, target, seconds):
    quads = float(np.mean(mesh.face_sizes == 4))
    interior = mesh.vertex_valence[~mesh.is_boundary_vertex]
    regular = float(np.mean(interior == 4)) if interior.size else float("nan")
    topology = cages.cage_topology(mesh)
    valid = "yes" if topology == expected else f"no: g{topology['genus']} b{topology['boundary_loops']}"
    d = ccjax.surface_distance(mesh, positions, points, target, n_samples=30_000).relative()
    return [f"{seconds:.2f}", mesh.n_vertices, mesh.n_faces, quads, regular, int(interior.max(initial=0)), valid,
            100 * d["to_surface_rms"], 100 * d["to_surface_max"], 100 * d["to_target_rms"], 100 * d["to_target_max"]]


def run_scan(name, path, sizes, rows, has_quadriflow):
    scan = trimesh.load(path, process=True)
    scan.remove_unreferenced_vertices()
    points = np.asarray(scan.vertices, np.float64)
    t = time.perf_counter()
    clean = cages.clean_surface(scan)
    filled = cages.fill_holes(clean)
    prepare = time.perf_counter() - t
    expected = cages.cage_topology(ccjax.Mesh(np.asarray(filled.faces), len(filled.vertices)))
    print(f"{name}: {len(points)} vertices, {len(scan.faces)} faces; cleaned and filled in {prepare:.2f} s; "
          f"cage must have {expected}", flush=True)

    def timed(label, n, build):
        t = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                mesh, positions = build()
        except (ValueError, RuntimeError) as error:
            rows.append([name, n, label, "failed: " + str(error)[:60]] + [""] * 10)
            return None
        seconds = time.perf_counter() - t
        rows.append([name, n, label] + describe(mesh, positions, expected, points, filled, seconds))
        print("  ", rows[-1], flush=True)
        return mesh, positions

    for n in sizes:
        im = timed("im", n, lambda: cages.quad_remesh(filled, n, expected))
        if im is not None:
            timed("im+limit", n, lambda: (im[0], cages.fit_limit_to_surface(im[0], im[1], filled)))
        if has_quadriflow:
            qf = timed("quadriflow", n, lambda: cages.clean_cage(*quadriflow_cage(filled, n), filled))
            if qf is not None:
                timed("quadriflow+limit", n, lambda: (qf[0], cages.fit_limit_to_surface(qf[0], qf[1], filled)))
        timed("qem", n, lambda: ccjax.cage_from_scan((points, filled), 2 * n, method="qem", fit_limit=False))
        timed("qem+limit", n, lambda: ccjax.cage_from_scan((points, filled), 2 * n, method="qem"))
        timed("qem-quads+limit", n, lambda: ccjax.cage_from_scan((points, filled), n, method="qem-quads"))
        timed("points: im+limit", n, lambda: ccjax.cage_from_scan(points, n))


def decimation_times(name, path, sizes, rows):
    import fast_simplification

    scan = trimesh.load(path, process=True)
    vertices, faces = np.asarray(scan.vertices, np.float64), np.asarray(scan.faces, np.int32)
    for n in sizes:
        t = time.perf_counter()
        fast_simplification.simplify(vertices, faces, target_count=2 * n)
        fs = time.perf_counter() - t
        try:
            import pyfqmr

            t = time.perf_counter()
            simplifier = pyfqmr.Simplify()
            simplifier.setMesh(vertices, faces)
            simplifier.simplify_mesh(target_count=2 * n, aggressiveness=7, preserve_border=False, verbose=False)
            fq = f"{time.perf_counter() - t:.3f}"
        except ImportError:
            fq = "missing"
        t = time.perf_counter()
        scan.simplify_quadric_decimation(face_count=2 * n)
        tm = time.perf_counter() - t
        rows.append([name, n, f"{fs:.3f}", fq, f"{tm:.3f}"])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", default=",".join(SCANS), help="comma-separated names: " + ", ".join(SCANS))
    parser.add_argument("--sizes", default="500,1000,2000", help="comma-separated cage sizes (vertices)")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    try:
        import pyQuadriFlow  # noqa: F401

        has_quadriflow = True
    except ImportError:
        has_quadriflow = False
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, trimesh {trimesh.__version__}")
    print(f"libraries: {versions()}")
    print(f"load average at start (1, 5, 15 min): {os.getloadavg()}")
    rows, times = [], []
    for name in args.scans.split(","):
        run_scan(name, SHARED / SCANS[name], sizes, rows, has_quadriflow)
        decimation_times(name, SHARED / SCANS[name], sizes, times)
    header = ["scan", "n", "candidate", "time s", "V", "F", "quads", "val-4", "max val", "topology ok",
              "scan->surf RMS %", "max %", "surf->scan RMS %", "max %"]
    print_table("Cages (distances of the limit surface, % of the bounding-box diagonal)", header, rows)
    print_table("QEM decimation to 2 n triangles: seconds", ["scan", "n", "fast-simplification", "pyfqmr", "trimesh"],
                times)
    open_rows = []
    demosthenes = trimesh.load(SHARED / SCANS["demosthenes"], process=True)
    range_points = np.asarray(trimesh.load(SHARED / RANGE_IMAGE).vertices, np.float64)
    cases = [("demosthenes mesh", demosthenes, np.asarray(demosthenes.vertices), demosthenes),
             ("demosthenes points", np.asarray(demosthenes.vertices), np.asarray(demosthenes.vertices), demosthenes),
             ("bun000 points", range_points, range_points, None)]
    for label, scan, points, target in cases:
        for close in (True, False):
            t = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                mesh, positions = ccjax.cage_from_scan(scan, 1000, close_holes=close)
            seconds = time.perf_counter() - t
            d = ccjax.surface_distance(mesh, positions, points, target, n_samples=30_000).relative()
            topology = cages.cage_topology(mesh)
            open_rows.append([label, f"close_holes={close}", f"{seconds:.2f}", mesh.n_vertices, mesh.n_faces,
                              f"{topology['components']}/{topology['genus']}/{topology['boundary_loops']}",
                              100 * d["to_surface_rms"], 100 * d["to_surface_max"], 100 * d["to_target_rms"]])
    print_table(f"Open scans, 1,000 faces, whole cage_from_scan (Demosthenes open at the neck; {RANGE_IMAGE}: "
                f"{len(range_points)} points; surface -> scan: to the unfilled mesh, or to the points)",
                ["scan", "options", "time s", "V", "F", "comp/genus/loops", "scan->surf RMS %", "max %",
                 "surf->scan RMS %"], open_rows)
    print(f"\nload average at end (1, 5, 15 min): {os.getloadavg()}")


if __name__ == "__main__":
    main()
