"""Fit a batch of scans at once, split across the available devices (`jax.sharding`).

Four scans (the Stanford bunny and armadillo, Demosthenes, Nefertiti; Spot's points when they are missing)
are normalised and each gets the same-topology start, a quad sphere stretched around it
(`ccjax.enclosing_sphere_cage`), so that one `ccjax.Subdivide` layer serves the whole batch. Each optax step
(Adam on a Chamfer loss between the refined cages and the scan points, plus a fairness term on the cages)
runs under `ccjax.batch_map`: every device refines and updates its share of the cages, the layer is
replicated. On several GPUs (or hosts, after `jax.distributed.initialize()`) the same code splits the
batch over them; on a CPU, `--host-devices 2` splits it over 2 XLA host devices. Writes
`batch_fit_sharded.png`.

Run: `python examples/batch_fit_sharded.py [out_dir] [--steps N] [--host-devices N] [--smoke]`.
(`ccjax.fit_cage` fits one scan with the lifted Levenberg-Marquardt method, far more precisely; this is the
data-parallel pattern for many scans.)
"""

import argparse
import os
import pathlib
import sys
import time

if __name__ == "__main__" and "--host-devices" in sys.argv:  # before JAX starts
    count = sys.argv[sys.argv.index("--host-devices") + 1]
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={count}"

import jax
import jax.numpy as jnp
import numpy as np
import optax

import ccjax

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _render import draw, pyplot, view  # noqa: E402

SCANS = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "scans"
FILES = {
    "bunny": "stanford_bunny/bun_zipper_res3.ply",
    "armadillo": "stanford_armadillo/armadillo.obj",
    "demosthenes": "demosthenes/demosthenes-low-res.obj",
    "nefertiti": "nefertiti/nefertiti-lowres.obj",
}


def load_targets(n_points: int) -> dict[str, np.ndarray]:
    """Each scan sampled to `n_points`, centred and scaled to a unit bounding-box diagonal."""
    out = {}
    for name, file in FILES.items():
        path = SCANS / file
        if path.exists():
            points, _ = ccjax.load_scan(path, n_points=n_points, seed=1)
        else:
            points, _ = ccjax.bundled_scan("spot-points")
            points = points[np.random.default_rng(len(out)).choice(len(points), n_points, replace=False)]
            name = f"spot ({name} missing)"
        points = points - points.mean(0)
        out[name] = points / np.linalg.norm(points.max(0) - points.min(0))
    return out


def chamfer(a, b):
    """Symmetric mean squared nearest-neighbour distance between `(n, 3)` and `(m, 3)` point sets."""
    d = jnp.sum(a * a, axis=-1)[:, None] + jnp.sum(b * b, axis=-1)[None, :] - 2.0 * a @ b.T
    return jnp.mean(jnp.min(d, axis=1)) + jnp.mean(jnp.min(d, axis=0))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", nargs="?", default="out")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--points", type=int, default=1500)
    parser.add_argument("--host-devices", type=int, default=None, help="XLA host devices (CPU), set before JAX")
    parser.add_argument("--smoke", action="store_true", help="a few steps on few points (for tests)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.steps, args.points = 3, 200
    out = pathlib.Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)

    targets = load_targets(args.points)
    names = list(targets)
    starts = [ccjax.enclosing_sphere_cage(t, n=6) for t in targets.values()]
    mesh = starts[0][0]  # every start has this topology
    sub = ccjax.Subdivide(mesh, levels=1, sharpness=False)
    cages = jnp.asarray(np.stack([c for _, c in starts]), jnp.float32)  # (B, n_vertices, 3)
    points = jnp.asarray(np.stack(list(targets.values())), jnp.float32)  # (B, n_points, 3)
    quads = jnp.asarray(mesh.face_verts.reshape(-1, 4))
    optimiser = optax.adam(3e-3)

    def loss(layer, cage, target):
        return chamfer(layer(cage), target) + 1e-3 * ccjax.laplacian_energy(cage, quads)

    def local_step(layer, cages, states, targets):
        """One Adam step for this device's share of the batch (a vmap over its shapes)."""

        def one(cage, state, target):
            value, grad = jax.value_and_grad(loss, argnums=1)(layer, cage, target)
            updates, state = optimiser.update(grad, state, cage)
            return optax.apply_updates(cage, updates), state, value

        return jax.vmap(one)(cages, states, targets)

    devices = ccjax.batch_mesh()
    step = ccjax.batch_map(local_step, in_axes=(None, 0, 0, 0), mesh=devices)
    states = jax.vmap(optimiser.init)(cages)  # one optimiser state per shape (batched, so it is split too)
    start, history = time.perf_counter(), []
    for _ in range(args.steps):
        cages, states, values = step(sub, cages, states, points)
        history.append(np.asarray(values))
    elapsed = time.perf_counter() - start
    history = np.stack(history)
    rms = np.sqrt(history[-1] / 2)
    print(f"{len(names)} scans on {devices.devices.size} device(s) ({jax.devices()[0].platform}): {args.steps} steps "
          f"in {elapsed:.1f} s (compile included); RMS Chamfer distance (fraction of the diagonal): "
          + ", ".join(f"{n} {r:.4f}" for n, r in zip(names, rms)))

    plt = pyplot()
    show = ccjax.Subdivide(mesh, levels=2, sharpness=False)
    rotation = view(azimuth=-80, elevation=10)
    figure = plt.figure(figsize=(3.2 * len(names), 6.6))
    for k, name in enumerate(names):
        ax = figure.add_subplot(2, len(names), k + 1)
        local = np.asarray(points[k]) @ rotation.T
        ax.scatter(local[:, 0], local[:, 1], s=1.0, c=local[:, 2], cmap="Greys", linewidths=0)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.set_title(f"{name}: {args.points} points", fontsize=10)
        ax = figure.add_subplot(2, len(names), len(names) + k + 1)
        draw(ax, np.asarray(show(cages[k])), np.asarray(show.faces), rotation=rotation,
             title=f"fitted sphere cage (RMS {rms[k]:.3f})")
    figure.suptitle(f"{len(names)} fits in one batch over {devices.devices.size} device(s)")
    figure.savefig(out / "batch_fit_sharded.png", dpi=100, bbox_inches="tight")
    plt.close(figure)
    print(f"wrote {out / 'batch_fit_sharded.png'}")
    return {"steps": args.steps, "seconds": elapsed, "devices": devices.devices.size, "rms": rms.tolist()}


if __name__ == "__main__":
    main()
