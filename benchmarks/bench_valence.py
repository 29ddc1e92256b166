"""Extreme valence: accuracy of refinement, limit stencils and exact evaluation around poles, and build times.

    python benchmarks/bench_valence.py                     # valences 3 .. 500 and OpenSubdiv's pole64/pole360
    python benchmarks/bench_valence.py --valences 8 64 --levels 3

For each pole (OpenSubdiv's `catmark_pole<N>`: `N` triangles around a vertex, a ring of quads around them; after
one refinement an interior vertex of valence `N`), the reference is float64 host refinement to level `L` followed
by the exact limit masks at level `L` (`ccjax._limit.masks`). Errors are the largest distance to that reference
over every vertex of level `L` (for evaluation: every chart incidence of every vertex, so the points next to the
pole are the sub-patches of level `L` of its tabulated powers), relative to the cage's bounding-box diagonal:

- refinement: `subdivision_operator` (float32 and float64 weights) against scipy's float64 product;
- limit stencils: `limit_operator(mesh, L).positions`;
- exact evaluation: `LimitEvaluator` at the chart parameters of the level-`L` vertices.
"""

import argparse
import pathlib
import sys
import time

import jax
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import ccjax  # noqa: E402
from _common import machine_line, print_table  # noqa: E402
from ccjax._limit.masks import limit_masks  # noqa: E402
from ccjax._ptex import PtexCharts  # noqa: E402
from meshgen import pole  # noqa: E402


def errors(mesh, positions, levels: int) -> dict:
    """The errors and build times of one cage (see the module docstring)."""
    diag = float(np.linalg.norm(np.ptp(positions, axis=0)))
    start = time.perf_counter()
    h = ccjax.hierarchy(mesh, levels)
    refined = h.composite() @ positions
    reference = limit_masks(h.mesh)[0] @ refined
    host_seconds = time.perf_counter() - start
    vertex, chart, u, v = PtexCharts(mesh, refined=h.meshes[1:]).vertex_charts(levels)
    row = {"host": host_seconds}
    for dtype, x64 in (("f32", False), ("f64", True)):
        with jax.enable_x64(x64):
            points = positions.astype(np.float64 if x64 else np.float32)
            op = ccjax.subdivision_operator(h)
            row[f"refine {dtype}"] = np.abs(np.asarray(op(points), np.float64) - refined).max() / diag
            lim = ccjax.limit_operator(mesh, levels)
            row[f"stencil {dtype}"] = np.abs(np.asarray(lim.positions(points), np.float64) - reference).max() / diag
            start = time.perf_counter()
            ev = ccjax.LimitEvaluator(mesh)
            row[f"build {dtype}"] = time.perf_counter() - start
            got = np.asarray(ev(points, chart, u.astype(points.dtype), v.astype(points.dtype)), np.float64)
            row[f"eval {dtype}"] = np.abs(got - reference[vertex]).max() / diag
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--valences", type=int, nargs="*", default=[3, 5, 8, 16, 32, 100, 200, 500])
    parser.add_argument("--levels", type=int, default=3)
    parser.add_argument("--no-files", action="store_true", help="skip OpenSubdiv's pole64 and pole360")
    args = parser.parse_args(argv)
    cases = [(f"pole {n}", *pole(n)) for n in args.valences]
    if not args.no_files:
        for n in (64, 360):
            cases.append((f"catmark_pole{n}", *ccjax.load_obj(ROOT / "tests" / "data" / f"catmark_pole{n}.obj")))
    rows = []
    for name, mesh, positions in cases:
        r = errors(mesh, positions, args.levels)
        rows.append([name, r["refine f32"], r["refine f64"], r["stencil f32"], r["stencil f64"], r["eval f32"],
                     r["eval f64"], r["host"], r["build f32"]])
        print(name, {k: f"{val:.2e}" for k, val in r.items()}, flush=True)
    print_table(
        f"Error against float64 refinement + limit masks at level {args.levels} (relative to the cage diagonal); "
        "build times in s",
        ["cage", "refine f32", "refine f64", "stencils f32", "stencils f64", "eval f32", "eval f64",
         "hierarchy + masks s", "LimitEvaluator s"],
        rows,
    )
    print(machine_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
