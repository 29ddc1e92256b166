"""Differentiable sharpness: recover where the creases of a cage are, and how sharp, from refined points.

`catmark_cubes_semisharp` (OpenSubdiv's test shape: four cubes with edge creases of sharpness 0.1 to 5 and two
sharp corners) is refined 5 levels with its tags: the target points. Starting from zero sharpness on every
edge, `ccjax.Subdivide(mesh, levels=5)(x, edge_sharpness=s)` is fitted to them by gradient descent on `s`
(optax's Rprop: sharpness gradients shrink by ~2x per level as a crease's influence recedes into finer
levels, so a sign-based step works best); the corner tags are kept. Writes `learn_creases.png`.

Run: `python examples/learn_creases.py [out_dir] [--steps N] [--smoke]`.
"""

import argparse
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import ccjax

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _render import draw, pyplot, view  # noqa: E402

DATA = pathlib.Path(__file__).resolve().parents[1] / "tests" / "data"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", nargs="?", default="out")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--levels", type=int, default=5)
    parser.add_argument("--smoke", action="store_true", help="a few steps at 2 levels (for tests)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.steps, args.levels = 5, 2
    out = pathlib.Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)

    mesh, positions = ccjax.load_obj(DATA / "catmark_cubes_semisharp.obj")
    sub = ccjax.Subdivide(mesh, levels=args.levels)
    x = jnp.asarray(positions, jnp.float32)
    target = sub(x)  # the mesh's own tags
    truth = mesh.edge_sharpness

    def loss(s):
        return jnp.mean(jnp.sum((sub(x, edge_sharpness=s) - target) ** 2, axis=-1))

    optimiser = optax.rprop(0.05, eta_plus=1.1)  # slower step growth than the default 1.2: no overshoot

    @jax.jit
    def step(s, state):
        value, grad = jax.value_and_grad(loss)(s)
        updates, state = optimiser.update(grad, state, s)
        s = jnp.clip(optax.apply_updates(s, updates), 0.0, float(args.levels))  # beyond `levels`: no effect
        return s, state, value

    s = jnp.zeros(mesh.n_edges)
    state, history = optimiser.init(s), []
    start = time.perf_counter()
    for _ in range(args.steps):
        s, state, value = step(s, state)
        history.append(float(value))
    elapsed = time.perf_counter() - start
    learned = np.asarray(s)
    error = float(np.abs(learned - np.minimum(truth, args.levels)).max())
    print(f"{args.steps} steps in {elapsed:.1f} s (compile included): loss {history[0]:.2e} -> {history[-1]:.2e}; "
          f"max |learned - true sharpness| over {mesh.n_edges} edges: {error:.2e}")
    for value in np.unique(truth[truth > 0]):
        picked = learned[truth == value]
        print(f"  true {value:g}: learned {picked.min():.4f} .. {picked.max():.4f} ({picked.size} edges)")

    plt = pyplot()
    from matplotlib.collections import LineCollection

    rotation = view(azimuth=-60, elevation=25, up=2)
    fine = np.asarray(sub(x, edge_sharpness=s))
    figure = plt.figure(figsize=(15, 4.4))
    grid = figure.add_gridspec(1, 4, width_ratios=[1, 1, 0.04, 1.1], wspace=0.15)
    for k, (name, values) in enumerate([("true sharpness", truth), ("learned from zero", learned)]):
        ax = figure.add_subplot(grid[k])
        draw(ax, fine, np.asarray(sub.faces), rotation=rotation, colour=(0.8, 0.8, 0.8), title=name)
        ends = (np.asarray(positions) @ rotation.T)[mesh.edges][:, :, :2]
        lines = LineCollection(ends, array=values, cmap="plasma", norm=plt.Normalize(0, 5), linewidths=2.5)
        ax.add_collection(lines)
    figure.colorbar(lines, cax=figure.add_subplot(grid[2]), label="edge sharpness")
    ax = figure.add_subplot(grid[3])
    ax.semilogy(history)
    ax.yaxis.tick_right()
    ax.yaxis.set_label_position("right")
    ax.set(xlabel="Rprop step", ylabel="mean squared distance to the target points",
           title=f"fit of {mesh.n_edges} edge sharpnesses (level {args.levels})")
    ax.grid(alpha=0.3)
    figure.savefig(out / "learn_creases.png", dpi=110, bbox_inches="tight")
    plt.close(figure)
    print(f"wrote {out / 'learn_creases.png'}")
    return {"steps": args.steps, "seconds": elapsed, "max_error": error, "loss": (history[0], history[-1])}


if __name__ == "__main__":
    main()
