"""From raw scans to fitted subdivision surfaces: `ccjax.fit_scan` against QEM decimation at equal vertex counts.

For the Stanford bunny (holes in its base), the armadillo, Nefertiti and Demosthenes (open at the neck)
(`../shared/data/scans/`), at about 500, 1,000 and 2,000 control vertices: `ccjax.fit_scan` (cage from the scan,
fit, defaults) and, in the same run, quadric decimation of the scan (`fast-simplification`) to the same number
of vertices, both measured the same way (`ccjax.mesh_distance` on a triangle mesh: the limit surface
tessellated at level 3, or the decimated mesh), relative to the scan's bounding-box diagonal:

- scan -> surface RMS and max over the scan's vertices;
- surface -> scan RMS and max of 50,000 area samples to the scan's triangles, leaving out the surface that lies
  over the scan's holes (nearer to the patches that close them than to the scan); its share of the area is given;
- symmetric RMS (both directions pooled) and max;
- the fit's wall time (cage and fit; metrics excluded) and its compile time.

`--refinements K` adds, per scan and size, the coarse-to-fine fit (`refinements=K`: a cage of `size / 4^K`
faces, refined `K` times and refit) to compare with the direct fit. `--points` adds the fit of the scan's vertices
alone, as a bare point cloud (the surface reconstructed first), measured against the scan mesh like the others,
and prints its RMS over the mesh input's (the issue allows 1.5x). `--plot DIR` saves a picture per fit.

    python benchmarks/bench_scan.py                             # all scans, 500 / 1,000 / 2,000
    python benchmarks/bench_scan.py --sizes 1000 --refinements 1 --plot benchmarks/figures
    python benchmarks/bench_scan.py --sizes 1000 --points         # and from the bare points

The machine's load (`os.getloadavg`) is printed before and after: timings on a shared machine are noisy.
"""

import argparse
import dataclasses
import os
import pathlib
import time
import warnings

import numpy as np
import trimesh

from _common import SCANS, machine_line, print_table

import ccjax
from ccjax._fit.cage_from_scan import scan_surface
from ccjax._fit.metrics import mesh_distance

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "scans"


def qem(surface, n_vertices: int):
    """Quadric decimation of `surface` to about `n_vertices` vertices: a `trimesh.Trimesh`."""
    import fast_simplification

    vertices = np.asarray(surface.vertices, np.float32)
    faces = np.asarray(surface.faces, np.int32)
    reduction = 1.0 - n_vertices / len(vertices)
    out_vertices, out_faces = fast_simplification.simplify(vertices, faces, target_reduction=max(reduction, 0.0))
    decimated = trimesh.Trimesh(out_vertices, out_faces, process=True)
    decimated.remove_unreferenced_vertices()
    return decimated


def row(name, size, kind, n_vertices, distance, seconds=float("nan"), compiling=float("nan"), total=float("nan")):
    r = distance.relative()
    return [name, size, kind, n_vertices, 100 * r["rms"], 100 * r["max"], 100 * r["to_surface_rms"],
            100 * r["to_surface_max"], 100 * r["to_target_rms"], 100 * r["to_target_max"],
            100 * distance.over_holes_area, seconds, compiling, total]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scans", nargs="+", default=list(SCANS), choices=list(SCANS))
    parser.add_argument("--sizes", nargs="+", type=int, default=[500, 1000, 2000])
    parser.add_argument("--refinements", type=int, default=0, help="also fit coarse to fine with this many steps")
    parser.add_argument("--points", action="store_true", help="also fit the scan's vertices alone (no faces)")
    parser.add_argument("--plot", default=None, help="directory for a picture per fit")
    parser.add_argument("--polish", type=int, default=None, help="fit_scan's polish (default: its default)")
    parser.add_argument("--refits", type=int, default=None, help="fit_scan's refits (default: its default)")
    parser.add_argument("--tol", type=float, default=None, help="fit_scan's tol (default: its default)")
    parser.add_argument("--coverage", type=float, default=None,
                        help="fit_scan's method is ccjax.Lifted(coverage=...) (default: fit_scan's default)")
    parser.add_argument("--max-steps", type=int, default=None, help="fit_scan's max_steps (default: its default)")
    args = parser.parse_args()
    print(machine_line())
    print(f"load average before: {os.getloadavg()}")
    rows = []
    for name in args.scans:
        points, surface = ccjax.load_scan(SHARED / SCANS[name])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, hole_fill = scan_surface(points, surface)
        for size in args.sizes:
            variants = [(0, False)] + ([(args.refinements, False)] if args.refinements else [])
            variants += [(0, True)] if args.points else []
            n_vertices = None
            for refinements, bare in variants:
                start = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    options = {k: v for k, v in (("tol", args.tol), ("max_steps", args.max_steps)) if v is not None}
                    if args.coverage is not None:
                        options["method"] = ccjax.Lifted(coverage=args.coverage)
                    result = ccjax.fit_scan(points if bare else (points, surface), size, refinements=refinements,
                                            progress=False, polish=args.polish, refits=args.refits,
                                            metrics=not bare, **options)
                seconds = result.timings["cage"] + result.timings["fit"]
                kind = "points" if bare else "fit_scan" if refinements == 0 else f"fit_scan r={refinements}"
                if bare:  # measured against the scan mesh like the mesh input, not against the points alone
                    result = dataclasses.replace(result, surface_distance=ccjax.surface_distance(
                        result.mesh, result.positions, points, surface, hole_fill=hole_fill))
                    mesh_rms = next(r[4] for r in rows if r[:3] == [name, size, "fit_scan"])
                    print(f"{name} {size} points: RMS x{100 * result.surface_distance.relative()['rms'] / mesh_rms:.2f}"
                          " the mesh input's", flush=True)
                n_vertices = result.mesh.n_vertices if n_vertices is None else n_vertices
                rows.append(row(name, size, kind, result.mesh.n_vertices, result.surface_distance, seconds,
                                result.compile_time, result.timings["total"]))
                print(f"{name} {size} {kind}: {result.surface_distance} ({seconds:.1f} s, "
                      f"{result.compile_time:.1f} s compiling, {time.perf_counter() - start:.1f} s with metrics)",
                      flush=True)
                if args.plot:
                    os.makedirs(args.plot, exist_ok=True)
                    ccjax.plot_fit(os.path.join(args.plot, f"scan_{name}_{size}_r{refinements}.png"),
                                   result.initial_mesh, result.initial_positions, result, points, surface,
                                   title=f"fit_scan {name}, {result.mesh.n_vertices} control vertices")
            start = time.perf_counter()
            decimated = qem(surface, n_vertices)
            seconds = time.perf_counter() - start
            distance = mesh_distance(decimated, points, surface, hole_fill=hole_fill)
            rows.append(row(name, size, "QEM", len(decimated.vertices), distance, seconds, 0.0, seconds))
            print(f"{name} {size} QEM: {distance}", flush=True)
    print_table(
        "fit_scan vs QEM decimation (distances in % of the bounding-box diagonal; time = cage + fit, s; total = "
        "fit_scan's whole call, load and metrics included)",
        ["scan", "size", "surface", "vertices", "sym RMS", "sym max", "scan>surf RMS", "scan>surf max",
         "surf>scan RMS", "surf>scan max", "over holes %", "time", "compile", "total"],
        rows,
    )
    print("\nratios QEM / fit_scan (symmetric RMS, max)")
    for index, r in enumerate(rows):
        if r[2] == "QEM":
            for fit in rows[:index]:
                if fit[0] == r[0] and fit[1] == r[1] and fit[2] != "QEM":
                    print(f"  {r[0]} {r[1]} {fit[2]}: RMS x{r[4] / fit[4]:.2f}, max x{r[5] / fit[5]:.2f}")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
