"""Subdivision operator: build time, apply (forward) and VJP against scipy CSR and a naive JAX kernel.

Run: `python benchmarks/bench_operator.py [--quick]`. Prints one table per mesh, levels 1 to 3, with
ratios against scipy CSR applied to the same matrix in the same process (ratio < 1: ccjax is faster), a naive
JAX kernel (gather all entries, `segment_sum`), and Blender's Subdivision Surface modifier (OpenSubdiv)
when bpy is importable here or in `.venv-oracle`.

Last run (2026-12-13, 2-core x86_64 VM, with two other jobs loading both cores, so times are pessimistic;
unloaded, the level-3 torus forward apply measured 41 ms against scipy's 91 ms):

x86_64, 2 cores, python 3.11.7, jax 0.10.2, numpy 2.4.6, scipy 1.17.1

torus 200x200 (40,000 quads): 40000 control points, 40000 faces
level |    rows |      nnz | build s | fwd ms | scipy ms | fwd/scipy | naive jax ms | vjp ms | vjp/fwd | scipy A.T ms | blender first s / update
------+---------+----------+---------+--------+----------+-----------+--------------+--------+---------+--------------+-------------------------
    1 |  160000 |  1000000 |   0.566 |   2.33 |     2.95 |      0.79 |         9.09 |   1.37 |   0.589 |         2.41 |          0.226 / 80.5 ms
    2 |  640000 |  6760000 |    2.01 |   9.91 |     37.3 |     0.266 |          144 |   14.1 |    1.42 |           22 |            1.01 / 207 ms
    3 | 2560000 | 33640000 |    11.8 |    134 |      149 |     0.901 |          713 |   64.1 |   0.477 |          136 |            4.14 / 666 ms

icosphere(5) (20,480 triangles): 10242 control points, 20480 faces
level |   rows |      nnz | build s | fwd ms | scipy ms | fwd/scipy | naive jax ms | vjp ms | vjp/fwd | scipy A.T ms | blender first s / update
------+--------+----------+---------+--------+----------+-----------+--------------+--------+---------+--------------+-------------------------
    1 |  61442 |   256002 |    0.24 |  0.773 |    0.638 |      1.21 |         2.38 |  0.474 |   0.613 |        0.691 |         0.0671 / 43.2 ms
    2 | 245762 |  2098842 |   0.492 |   3.61 |     8.82 |      0.41 |           27 |   5.65 |    1.56 |         9.38 |           0.492 / 227 ms
    3 | 983042 | 10207122 |     1.5 |   27.8 |     90.2 |     0.308 |          216 |   30.8 |    1.11 |         46.3 |            1.78 / 308 ms

catmark_car (creased, 1,575 quads): 1642 control points, 1575 faces
level |   rows |     nnz | build s | fwd ms | scipy ms | fwd/scipy | naive jax ms | vjp ms | vjp/fwd | scipy A.T ms | blender first s / update
------+--------+---------+---------+--------+----------+-----------+--------------+--------+---------+--------------+-------------------------
    1 |   6397 |   36150 |   0.245 |  0.119 |   0.0932 |      1.27 |         0.34 |  0.169 |    1.43 |       0.0936 |        0.00447 / 1.49 ms
    2 |  25357 |  236802 |   0.298 |  0.675 |    0.595 |      1.13 |         2.16 |   0.74 |     1.1 |        0.526 |         0.0268 / 4.58 ms
    3 | 101077 | 1164954 |   0.819 |   2.34 |     3.46 |     0.677 |         11.3 |   3.99 |     1.7 |         3.07 |          0.145 / 30.9 ms
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

import ccjax
from _common import SHARED, best_time, blender_times, machine_line, print_table, torus


def naive_apply(rows, cols, weights, n_out):
    @jax.jit
    def apply(x):
        return jax.ops.segment_sum(weights[:, None] * x[cols], rows, num_segments=n_out, indices_are_sorted=True)

    return apply


def bench_mesh(name, mesh, positions, levels_list, with_blender=True):
    rows = []
    x = jnp.asarray(positions, jnp.float32)
    for levels in levels_list:
        start = time.perf_counter()
        op = ccjax.subdivision_operator(mesh, levels=levels)
        build = time.perf_counter() - start
        apply = jax.jit(lambda o, x: o(x))
        forward = best_time(lambda: apply(op, x))
        cotangent = jnp.ones((op.shape[0], 3), jnp.float32)
        vjp = jax.jit(lambda o, x, c: jax.vjp(o, x)[1](c)[0])
        backward = best_time(lambda: vjp(op, x, cotangent))
        matrix = op.to_scipy().astype(np.float32)
        host = np.asarray(positions, np.float32)
        scipy_time = best_time(lambda: matrix @ host)
        scipy_t = matrix.T.tocsr()
        host_ct = np.ones((op.shape[0], 3), np.float32)
        scipy_vjp = best_time(lambda: scipy_t @ host_ct)
        coo = matrix.tocoo()
        naive = naive_apply(jnp.asarray(coo.row), jnp.asarray(coo.col), jnp.asarray(coo.data), op.shape[0])
        naive_time = best_time(lambda: naive(x))
        blender = blender_times(positions, mesh.faces_list(), levels, mesh.boundary) if with_blender else None
        rows.append([
            levels, op.shape[0], op.nnz, build, forward * 1e3, scipy_time * 1e3, forward / scipy_time,
            naive_time * 1e3, backward * 1e3, backward / forward, scipy_vjp * 1e3,
            "n/a" if blender is None else f"{blender[0]:.3g} / {blender[1] * 1e3:.3g} ms",
        ])
    print_table(
        f"{name}: {mesh.n_vertices} control points, {mesh.n_faces} faces",
        ["level", "rows", "nnz", "build s", "fwd ms", "scipy ms", "fwd/scipy", "naive jax ms", "vjp ms",
         "vjp/fwd", "scipy A.T ms", "blender first s / update"],
        rows,
    )


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="levels 1-2 only, no Blender")
    parser.add_argument("--no-blender", action="store_true")
    args = parser.parse_args()
    levels = [1, 2] if args.quick else [1, 2, 3]
    blender = not (args.quick or args.no_blender)
    print(machine_line())
    faces, positions = torus(200, 200)
    bench_mesh("torus 200x200 (40,000 quads)", ccjax.Mesh(faces), positions, levels, blender)
    sphere = trimesh.creation.icosphere(5)
    mesh, points = ccjax.Mesh.from_trimesh(sphere)
    bench_mesh("icosphere(5) (20,480 triangles)", mesh, points, levels, blender)
    car = SHARED / "opensubdiv" / "catmark_car.obj"
    if car.exists():
        mesh, points = ccjax.load_obj(car)
        try:
            bench_mesh("catmark_car (creased, 1,575 quads)", mesh, points, levels, blender)
        except NotImplementedError as error:
            print(f"\ncatmark_car: not supported yet: {error}")


if __name__ == "__main__":
    main()
