"""The layer Modules: data-parallel batches over host devices, the cost of differentiable sharpness, limit-
surface integrals and sampling.

Run: `python benchmarks/bench_layers.py [--quick]`. Tables:

1. 64 Spot cages refined to level 3 (`Subdivide`, float32, forward and forward + gradient of a loss), on 1
   and 2 XLA host devices (`--xla_force_host_platform_device_count`, each in its own process, since the
   device count is fixed when JAX starts): unsharded `jit`, `batch_map` (`shard_map`) and `jit` on
   `shard_batch`-placed input. Ratios are against the 1-device unsharded run. Host devices share the
   machine's cores, so the speed-up is bounded by the cores XLA already used for one device.
2. Spot refined to level 3: the sharpness path (`sub(x, edge_sharpness=s)`) against the composite operator
   (`sub(x)`, tags baked in) and against scipy (`ccjax.subdivide` with the tags: host refinement + sparse
   products, what one would redo per sharpness value without the sharpness path).
3. `LimitSurface` on Spot: quadrature area/volume, thin-plate energy, sampling, curvature.
"""

import argparse
import json
import os
import subprocess
import sys

import numpy as np

from _common import ROOT, machine_line, print_table

DEVICE_SCRIPT = r"""
import json, os, sys, time
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=" + sys.argv[1]
import jax, jax.numpy as jnp, numpy as np, equinox as eqx
sys.path.insert(0, sys.argv[2])
import ccjax
from _common import best_time

mesh, cage = ccjax.bundled_cage("spot")
sub = ccjax.Subdivide(mesh, levels=3, sharpness=False)
batch = int(sys.argv[3])
rng = np.random.default_rng(0)
x = jnp.asarray(cage[None] + 0.01 * rng.normal(size=(batch,) + cage.shape), jnp.float32)
w = jnp.asarray(rng.normal(size=(batch, sub.n_fine, 3)), jnp.float32)
forward = eqx.filter_jit(lambda layer, x: layer(x))
grad = eqx.filter_jit(jax.grad(lambda x, layer: jnp.sum(w * layer(x))))
mapped = ccjax.batch_map(lambda layer, x: layer(x), in_axes=(None, 0))
mapped_grad = ccjax.batch_map(lambda layer, x, w: jax.grad(lambda x: jnp.sum(w * layer(x)))(x), in_axes=(None, 0, 0))
placed, placed_w = ccjax.shard_batch((x, w))
placed_grad = eqx.filter_jit(jax.grad(lambda x, layer, w: jnp.sum(w * layer(x))))
out = {"devices": len(jax.devices()),
       "jit": best_time(lambda: forward(sub, x)), "jit_grad": best_time(lambda: grad(x, sub)),
       "batch_map": best_time(lambda: mapped(sub, x)), "batch_map_grad": best_time(lambda: mapped_grad(sub, x, w)),
       "shard_batch": best_time(lambda: forward(sub, placed)),
       "shard_batch_grad": best_time(lambda: placed_grad(placed, sub, placed_w))}
out["error"] = float(jnp.abs(mapped(sub, x) - forward(sub, x)).max())
print(json.dumps(out))
"""


def device_table(batch: int) -> None:
    runs = {}
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    for devices in (1, 2):
        result = subprocess.run([sys.executable, "-c", DEVICE_SCRIPT, str(devices), str(ROOT / "benchmarks"),
                                 str(batch)], capture_output=True, text=True, env=env, cwd=ROOT)
        if result.returncode:
            raise RuntimeError(result.stderr[-2000:])
        runs[devices] = json.loads(result.stdout.strip().splitlines()[-1])
    base = runs[1]["jit"]
    base_grad = runs[1]["jit_grad"]
    rows = []
    for devices, run in runs.items():
        for name in ("jit", "batch_map", "shard_batch"):
            rows.append([devices, name, run[name] * 1e3, batch / run[name], base / run[name],
                         run[name + "_grad"] * 1e3, batch / run[name + "_grad"], base_grad / run[name + "_grad"]])
    print_table(
        f"{batch} Spot cages -> level 3 ({runs[1]['devices']} / {runs[2]['devices']} host devices), float32; "
        f"max |batch_map - jit| = {runs[2]['error']:.1e}",
        ["devices", "how", "forward ms", "cages/s", "vs 1-device jit", "grad ms", "cages/s", "vs 1-device jit"],
        rows,
    )


def sharpness_table() -> None:
    import jax
    import jax.numpy as jnp

    import ccjax
    from _common import best_time

    mesh, cage = ccjax.bundled_cage("spot")
    rng = np.random.default_rng(0)
    s = rng.uniform(0, 3, mesh.n_edges) * (rng.random(mesh.n_edges) < 0.2)
    tagged = mesh.with_tags(edge_sharpness=s)
    sub = ccjax.Subdivide(tagged, levels=3)
    x = jnp.asarray(cage, jnp.float32)
    sj = jnp.asarray(s, jnp.float32)
    w = jnp.asarray(rng.normal(size=(sub.n_fine, 3)), jnp.float32)
    op = jax.jit(lambda layer, x: layer(x))
    sharp = jax.jit(lambda layer, x, s: layer(x, edge_sharpness=s))
    grad_x = jax.jit(jax.grad(lambda x, layer: jnp.sum(w * layer(x))))
    grad_sharp_x = jax.jit(jax.grad(lambda x, layer, s: jnp.sum(w * layer(x, edge_sharpness=s))))
    grad_s = jax.jit(jax.grad(lambda s, layer, x: jnp.sum(w * layer(x, edge_sharpness=s))))
    scipy_time = best_time(lambda: ccjax.subdivide(mesh.with_tags(edge_sharpness=s), cage, 3)[1], repeats=3)
    error = float(jnp.abs(sharp(sub, x, sj) - op(sub, x)).max())
    times = [
        ("operator sub(x) (tags baked in)", best_time(lambda: op(sub, x))),
        ("sharpness path sub(x, edge_sharpness=s)", best_time(lambda: sharp(sub, x, sj))),
        ("grad w.r.t. x: operator", best_time(lambda: grad_x(x, sub))),
        ("grad w.r.t. x: sharpness path", best_time(lambda: grad_sharp_x(x, sub, sj))),
        ("grad w.r.t. s: sharpness path", best_time(lambda: grad_s(sj, sub, x))),
        ("scipy: refine with the tags + sparse products (host)", scipy_time),
    ]
    print_table(
        f"Spot -> level 3 ({sub.n_fine} points), {int((s > 0).sum())} semi-sharp edges, float32; "
        f"max |sharpness path - operator| = {error:.1e}",
        ["", "ms", "vs scipy"],
        [[name, t * 1e3, t / scipy_time] for name, t in times],
    )


def limit_table(n_samples: int) -> None:
    import jax
    import jax.numpy as jnp

    import ccjax
    from _common import best_time

    mesh, cage = ccjax.bundled_cage("spot")
    surf = ccjax.LimitSurface(mesh, levels=3, sharpness=False)
    x = jnp.asarray(cage, jnp.float32)
    rng = np.random.default_rng(1)
    chart = jnp.asarray(rng.integers(0, mesh.n_ptex_faces, n_samples), jnp.int32)
    u, v = (jnp.asarray(rng.random(n_samples), jnp.float32) for _ in range(2))
    key = jax.random.key(0)
    q = surf.quad_chart.shape[0]
    rows = [
        [f"area ({q} Gauss points)", best_time(lambda: surf.area(x))],
        ["volume", best_time(lambda: surf.volume(x))],
        ["thin-plate energy", best_time(lambda: surf.thin_plate_energy(x))],
        ["grad of area", best_time(lambda: jax.grad(surf.area)(x))],
        [f"sample {n_samples} points", best_time(lambda: surf.sample(x, key, n_samples).position)],
        [f"curvature at {n_samples} points", best_time(lambda: surf.curvature(x, chart, u, v).mean)],
        ["limit points of level 3 (operator)", best_time(lambda: surf(x))],
    ]
    print_table(f"LimitSurface on Spot ({mesh.n_ptex_faces} charts), float32", ["", "ms"],
                [[name, t * 1e3] for name, t in rows])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="16 cages, 10k samples")
    args = parser.parse_args()
    print(machine_line())
    device_table(16 if args.quick else 64)
    sharpness_table()
    limit_table(10_000 if args.quick else 100_000)


if __name__ == "__main__":
    main()
