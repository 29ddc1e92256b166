"""Exact limit evaluation (`LimitEvaluator`) and closest points (`project`): points per second.

Run: `python benchmarks/bench_eval.py [--points N] [--quick] [--only torus|spot|icosphere|project]`. For the regular 200x200 (40k-quad)
torus, Spot's cage and `trimesh.creation.icosphere(5)` (every chart touches an extraordinary vertex: valence 5
and 6 after the triangles' first refinement) it times, in float32 under `jit` (after compilation), on
`N` random `(chart, u, v)` in random order: positions; positions with first derivatives; the gradient of a
loss on positions (and on first derivatives) with respect to the control points. Beside it, in the same
process, a dense reference: refine `k` levels with `subdivision_operator` and take the level-`k` vertex
nearest to each `(chart, u, v)` (one gather per point), with its error against the exact surface. Then
`project` of 100,000 queries near Spot's limit surface (float32, after compilation).

Anchors (from the issue, not measured here): OpenSubdiv 3.6's patch table evaluation, single thread,
positions + first derivatives, 1M random points: 5.0 M points/s on the torus, 4.8 M/s on Spot's cage,
1.5 M/s on the icosphere (Gregory end caps: approximate near extraordinary vertices). Goal: 2x those.
The machine may be shared: the `uptime` load is printed with the results.
"""

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import ccjax
from _common import best_time, machine_line, print_table, torus
from ccjax._ptex import PtexCharts


def nearest_vertex_table(mesh, level):
    """`(table (n_charts, g, g), g)`: the level-`level` vertex at each dyadic grid point of each chart."""
    vertex, chart, u, v = PtexCharts(mesh).vertex_charts(level)
    quad = mesh.face_sizes[mesh.ptex_faces()[0]] == 4
    g = 2**level + 1
    table = np.zeros((mesh.n_ptex_faces, g, g), dtype=np.int32)
    steps = np.where(quad[chart], 2**level, 2 ** (level - 1))
    i, j = np.rint(u * steps).astype(int), np.rint(v * steps).astype(int)
    # Charts of non-quad faces have a coarser grid: spread each of their vertices over its cell.
    for scale in (1, 2):
        sel = (2**level // steps) == scale
        for di in range(scale):
            for dj in range(scale):
                table[chart[sel], np.minimum(i[sel] * scale + di, g - 1), np.minimum(j[sel] * scale + dj, g - 1)] = vertex[sel]
    return jnp.asarray(table), g


def bench(name, mesh, positions, n_points, dense_level):
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    ev = ccjax.LimitEvaluator(mesh)
    build = time.perf_counter() - start
    x = jnp.asarray(positions, jnp.float32)
    chart = jnp.asarray(rng.integers(0, mesh.n_ptex_faces, n_points), dtype=jnp.int32)
    u = jnp.asarray(rng.random(n_points), dtype=jnp.float32)
    v = jnp.asarray(rng.random(n_points), dtype=jnp.float32)
    weights = jnp.asarray(rng.normal(size=(n_points, 3)), dtype=jnp.float32)

    positions_fn = jax.jit(lambda e, p, c, a, b: e(p, c, a, b))
    first_fn = jax.jit(lambda e, p, c, a, b: e.evaluate(p, c, a, b, derivatives=1))
    grad_fn = jax.jit(jax.grad(lambda p, e, c, a, b, w: jnp.sum(e(p, c, a, b) * w)))
    grad_first_fn = jax.jit(
        jax.grad(lambda p, e, c, a, b, w: jnp.sum(e.evaluate(p, c, a, b, 1).du * w + e.evaluate(p, c, a, b, 1).dv * w))
    )
    times = {
        "positions": best_time(lambda: positions_fn(ev, x, chart, u, v)),
        "positions + d/du, d/dv": best_time(lambda: first_fn(ev, x, chart, u, v)),
        "grad of positions w.r.t. control points": best_time(lambda: grad_fn(x, ev, chart, u, v, weights)),
        "grad of d/du, d/dv w.r.t. control points": best_time(lambda: grad_first_fn(x, ev, chart, u, v, weights)),
    }

    # Dense reference: deep subdivision, then the nearest level-k vertex of each point.
    op = ccjax.subdivision_operator(mesh, levels=dense_level)
    table, g = nearest_vertex_table(mesh, dense_level)

    @jax.jit
    def dense(o, p, c, a, b):
        refined = o(p)
        i = jnp.rint(a * (g - 1)).astype(jnp.int32)
        j = jnp.rint(b * (g - 1)).astype(jnp.int32)
        return refined[table[c, i, j]]

    dense_time = best_time(lambda: dense(op, x, chart, u, v))
    exact = positions_fn(ev, x, chart, u, v)
    diag = float(jnp.linalg.norm(x.max(0) - x.min(0)))
    dense_error = float(jnp.linalg.norm(dense(op, x, chart, u, v) - exact, axis=1).max()) / diag

    rows = [[label, t * 1e3, n_points / t / 1e6, t / dense_time] for label, t in times.items()]
    rows.append([f"dense reference: level {dense_level} ({op.shape[0]} vertices) + nearest vertex",
                 dense_time * 1e3, n_points / dense_time / 1e6, 1.0])
    print_table(
        f"{name}: {mesh.n_vertices} control points, {mesh.n_ptex_faces} charts, {ev.n_patches} patches, "
        f"build {build:.2f} s; {n_points} random points, float32; dense reference error "
        f"{dense_error:.2e} of the bbox diagonal (exact evaluation: 0)",
        ["", "ms", "M points/s", "time / dense"],
        rows,
    )


def bench_project(n_queries):
    """`project` of `n_queries` points within 2% of the diagonal of Spot's limit surface."""
    spot, spot_x = ccjax.bundled_cage("spot")
    ev = ccjax.LimitEvaluator(spot)
    x = jnp.asarray(spot_x, jnp.float32)
    rng = np.random.default_rng(1)
    chart = rng.integers(0, spot.n_ptex_faces, n_queries)
    on = np.asarray(ev(x, chart, rng.random(n_queries), rng.random(n_queries)))
    diag = float(np.linalg.norm(spot_x.max(0) - spot_x.min(0)))
    queries = jnp.asarray(on + 0.02 * diag * rng.normal(size=on.shape) / np.sqrt(3), jnp.float32)
    rows = []
    for starts in (1, 2):
        fn = jax.jit(lambda e, p, q, s=starts: ccjax.project(e, p, q, starts=s))
        start = time.perf_counter()
        jax.block_until_ready(fn(ev, x, queries))
        compile_time = time.perf_counter() - start
        t = best_time(lambda: fn(ev, x, queries), repeats=3)
        rows.append([f"project, starts={starts}" + (" (default on Spot)" if starts == 1 else ""), t * 1e3,
                     n_queries / t / 1e6, compile_time])
    print_table(f"Spot: project {n_queries} queries (within 2% of the diagonal), float32; goal < 1 s",
                ["", "ms", "M queries/s", "first call s"], rows)


def _load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--quick", action="store_true", help="100k points")
    parser.add_argument("--only", choices=["torus", "spot", "icosphere", "project"], action="append")
    args = parser.parse_args()
    n = 100_000 if args.quick else args.points
    only = set(args.only or ["torus", "spot", "icosphere", "project"])
    print(machine_line())
    print(f"load average at start: {_load()}")
    print("Anchors (issue): OpenSubdiv 3.6 single thread, positions + first derivatives, 1M random points: "
          "5.0 M points/s (torus), 4.8 M/s (Spot's cage), 1.5 M/s (icosphere(5)).")
    if "torus" in only:
        faces, tx = torus(200, 200)
        bench("torus 200x200", ccjax.Mesh(faces), tx, n, dense_level=2)
    if "spot" in only:
        spot, spot_x = ccjax.bundled_cage("spot")
        bench("Spot cage", spot, spot_x, n, dense_level=5)
    if "icosphere" in only:
        import trimesh

        sphere = trimesh.creation.icosphere(5)
        bench("icosphere(5)", ccjax.Mesh(np.asarray(sphere.faces)), np.asarray(sphere.vertices), n, dense_level=3)
    if "project" in only:
        bench_project(100_000)
    print(f"\nload average at end: {_load()}")


if __name__ == "__main__":
    main()
