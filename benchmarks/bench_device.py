"""Throughput on whatever `jax.devices()` offers (CPU, one or several GPUs): the subdivision operator, the
sharpness path, limit evaluation, and a short fit.

Run: `python benchmarks/bench_device.py [--quick]`. Everything is float32, timed after compilation with
results blocked on (`best_time`); batches are split over all devices with `ccjax.batch_map` when there are
several. Tables:

1. `Subdivide` (Spot -> level 3): one cage and a batch, forward and gradient; the sharpness path.
2. `LimitSurface` on Spot: exact evaluation with first derivatives at random `(chart, u, v)`, curvature,
   area-uniform sampling.
3. A short fit: `ccjax.fit_cage` (lifted Levenberg-Marquardt, a few steps, host loop around device solves)
   on Spot's bundled points, and a batched optax Chamfer fit of several cages (one `batch_map`-ed step).
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import ccjax
from _common import best_time, machine_line, print_table


def operator_table(mesh, cage, batch: int, rows: list) -> None:
    sub = ccjax.Subdivide(mesh, levels=3)
    rng = np.random.default_rng(0)
    x = jnp.asarray(cage, jnp.float32)
    xs = jnp.asarray(cage[None] + 0.01 * rng.normal(size=(batch,) + cage.shape), jnp.float32)
    s = jnp.asarray(rng.uniform(0, 2, mesh.n_edges) * (rng.random(mesh.n_edges) < 0.2), jnp.float32)
    forward = jax.jit(lambda layer, x: layer(x))
    grad = jax.jit(jax.grad(lambda x, layer: jnp.sum(layer(x) ** 2)))
    batched = ccjax.batch_map(lambda layer, x: layer(x), in_axes=(None, 0))
    batched_grad = ccjax.batch_map(lambda layer, x: jax.grad(lambda x: jnp.sum(layer(x) ** 2))(x), in_axes=(None, 0))
    sharp = jax.jit(lambda layer, x, s: layer(x, edge_sharpness=s))
    sharp_grad = jax.jit(jax.grad(lambda s, layer, x: jnp.sum(layer(x, edge_sharpness=s) ** 2)))
    n = sub.n_fine
    for name, fn, points in [
        ("forward, 1 cage", lambda: forward(sub, x), n),
        ("gradient, 1 cage", lambda: grad(x, sub), n),
        (f"forward, {batch} cages (batch_map)", lambda: batched(sub, xs), batch * n),
        (f"gradient, {batch} cages (batch_map)", lambda: batched_grad(sub, xs), batch * n),
        ("sharpness path forward, 1 cage", lambda: sharp(sub, x, s), n),
        ("sharpness path gradient w.r.t. s, 1 cage", lambda: sharp_grad(s, sub, x), n),
    ]:
        t = best_time(fn)
        rows.append([f"Subdivide level 3: {name}", t * 1e3, points / t / 1e6])


def limit_table(mesh, cage, n_points: int, rows: list) -> None:
    surf = ccjax.LimitSurface(mesh, levels=2, sharpness=False)
    rng = np.random.default_rng(1)
    x = jnp.asarray(cage, jnp.float32)
    chart = jnp.asarray(rng.integers(0, mesh.n_ptex_faces, n_points), jnp.int32)
    u, v = (jnp.asarray(rng.random(n_points), jnp.float32) for _ in range(2))
    evaluate = jax.jit(lambda s, x, c, a, b: s.evaluate(x, c, a, b, derivatives=1))
    curvature = jax.jit(lambda s, x, c, a, b: s.curvature(x, c, a, b).mean)
    sample = jax.jit(lambda s, x, k: s.sample(x, k, n_points).position)
    key = jax.random.key(0)
    for name, fn in [
        ("evaluate with first derivatives", lambda: evaluate(surf, x, chart, u, v)),
        ("mean and Gaussian curvature", lambda: curvature(surf, x, chart, u, v)),
        ("area-uniform samples", lambda: sample(surf, x, key)),
    ]:
        t = best_time(fn)
        rows.append([f"LimitSurface: {name} ({n_points} points)", t * 1e3, n_points / t / 1e6])


def fit_table(mesh, cage, batch: int, steps: int, rows: list) -> None:
    import optax

    points, _ = ccjax.bundled_scan("spot-points")
    rng = np.random.default_rng(2)
    start_cage = cage + 0.01 * rng.normal(size=cage.shape)
    start = time.perf_counter()
    result = ccjax.fit_cage(mesh, start_cage, points, max_steps=steps, progress=False, throw=False)
    total = time.perf_counter() - start
    rows.append([f"fit_cage (lifted LM, {steps} steps, {len(points)} points, compile included)", total * 1e3,
                 len(points) * steps / total / 1e6])

    sub = ccjax.Subdivide(mesh, levels=2, sharpness=False)
    targets = jnp.asarray(np.stack([points[rng.choice(len(points), 1000, replace=False)] for _ in range(batch)]),
                          jnp.float32)
    cages = jnp.asarray(np.stack([start_cage] * batch), jnp.float32)
    optimiser = optax.adam(1e-3)
    states = jax.vmap(optimiser.init)(cages)

    def local_step(layer, cages, states, targets):
        def one(cage, state, target):
            def loss(c):
                a = layer(c)
                d = jnp.sum(a * a, -1)[:, None] + jnp.sum(target * target, -1)[None, :] - 2 * a @ target.T
                return jnp.mean(jnp.min(d, 1)) + jnp.mean(jnp.min(d, 0))

            grad = jax.grad(loss)(cage)
            updates, state = optimiser.update(grad, state, cage)
            return optax.apply_updates(cage, updates), state

        return jax.vmap(one)(cages, states, targets)

    step = ccjax.batch_map(local_step, in_axes=(None, 0, 0, 0))
    t = best_time(lambda: step(sub, cages, states, targets))
    rows.append([f"optax Chamfer step, {batch} cages x 1000 points (batch_map)", t * 1e3, batch * 1000 / t / 1e6])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="smaller batches and point counts")
    args = parser.parse_args()
    print(machine_line())
    devices = jax.devices()
    print(f"devices: {len(devices)} x {devices[0].device_kind} ({devices[0].platform})")
    mesh, cage = ccjax.bundled_cage("spot")
    rows = []
    operator_table(mesh, cage, 16 if args.quick else 64, rows)
    limit_table(mesh, cage, 100_000 if args.quick else 1_000_000, rows)
    fit_table(mesh, cage, 4 if args.quick else 16, 3 if args.quick else 5, rows)
    print_table(f"throughput on {len(devices)} {devices[0].platform} device(s), float32", ["", "ms", "M points/s"],
                rows)


if __name__ == "__main__":
    main()
