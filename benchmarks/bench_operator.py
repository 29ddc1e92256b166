"""Subdivision operator: build time, apply (forward) and VJP against scipy CSR and a naive JAX kernel.

Run: `python benchmarks/bench_operator.py [--quick]`. Prints one table per mesh, levels 1 to 3, with
ratios against scipy CSR applied to the same matrix in the same process (ratio < 1: ccjax is faster), a naive
JAX kernel (gather all entries, `segment_sum`), and Blender's Subdivision Surface modifier (OpenSubdiv)
when bpy is importable here or in `.venv-oracle`.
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
