"""Exact limit evaluation (`LimitEvaluator`): points per second for random `(chart, u, v)`.

Run: `python benchmarks/bench_eval.py [--points N] [--quick]`. For Spot's cage and a 200x200 (40k-quad)
torus it times, in float32 under `jit`: positions; positions with first derivatives; the gradient of a
loss on positions (and on first derivatives) with respect to the control points. Beside it, in the same
process, a dense reference: refine `k` levels with `subdivision_operator` and take the level-`k` vertex
nearest to each `(chart, u, v)` (one gather per point), with its error against the exact surface.

Anchor (from the issue, not measured here): OpenSubdiv 3.6, single thread, evaluates its patch table
(positions + first derivatives) at about 4.6 M points/s on the regular 40k-quad torus and 0.85-1.4 M
points/s on meshes with extraordinary vertices, where it approximates with Gregory patches.
"""

import argparse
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


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--quick", action="store_true", help="100k points")
    args = parser.parse_args()
    n = 100_000 if args.quick else args.points
    print(machine_line())
    print("Anchor (issue): OpenSubdiv 3.6 single thread, positions + first derivatives: ~4.6 M points/s on the "
          "regular 40k-quad torus, 0.85-1.4 M points/s with extraordinary vertices (Gregory approximation).")
    spot, spot_x = ccjax.bundled_cage("spot")
    bench("Spot cage", spot, spot_x, n, dense_level=5)
    faces, tx = torus(200, 200)
    bench("torus 200x200", ccjax.Mesh(faces), tx, n, dense_level=2)


if __name__ == "__main__":
    main()
