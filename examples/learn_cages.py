"""A network that predicts cages: a small equinox MLP maps a learned latent code to offsets of Spot's cage,
for a batch of targets (Spot twisted, bent, squashed and stretched), trained end to end through
`ccjax.Subdivide` with a Chamfer loss between the refined surfaces and the target point clouds.

The `Subdivide` layer sits inside the model (an equinox Module): `eqx.filter_grad` differentiates the MLP and
the codes through it, optax updates them, and the layer's tables stay fixed. Writes `learn_cages.png`.

Run: `python examples/learn_cages.py [out_dir] [--steps N] [--smoke]`.
"""

import argparse
import pathlib
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

import ccjax

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _render import draw, pyplot  # noqa: E402


def deformations(points: np.ndarray) -> dict[str, np.ndarray]:
    """Spot (y-up) under four deformations."""
    centred = points - points.mean(0)
    x, y, z = centred.T
    twist = 1.2 * y
    bend = 1.2 * x
    return {
        "twisted": np.column_stack([x * np.cos(twist) - z * np.sin(twist), y, x * np.sin(twist) + z * np.cos(twist)]),
        "bent": np.column_stack([x, y + 0.5 * bend**2, z]),
        "squashed": centred * np.array([1.25, 0.7, 1.25]),
        "stretched": centred * np.array([1.3, 0.9, 0.8]),
    }


class CageNet(eqx.Module):
    """`code -> cage`: the rest cage plus offsets from an MLP; then refined by the `Subdivide` layer."""

    codes: jax.Array  # (n_shapes, latent), learned (an auto-decoder)
    mlp: eqx.nn.MLP
    rest: jax.Array
    subdivide: ccjax.Subdivide

    def __init__(self, subdivide, rest, n_shapes: int, latent: int, key):
        code_key, mlp_key = jax.random.split(key)
        self.codes = 0.1 * jax.random.normal(code_key, (n_shapes, latent))
        mlp = eqx.nn.MLP(latent, rest.size, width_size=64, depth=2, activation=jax.nn.softplus, key=mlp_key)
        # The last layer starts at zero: every code starts from the rest cage.
        last = mlp.layers[-1]
        self.mlp = eqx.tree_at(lambda m: (m.layers[-1].weight, m.layers[-1].bias), mlp,
                               (jnp.zeros_like(last.weight), jnp.zeros_like(last.bias)))
        self.rest = rest
        self.subdivide = subdivide

    def cages(self) -> jax.Array:
        offsets = jax.vmap(self.mlp)(self.codes).reshape((-1,) + self.rest.shape)
        return jax.lax.stop_gradient(self.rest)[None] + 0.1 * offsets

    def __call__(self) -> jax.Array:
        return self.subdivide(self.cages())  # (n_shapes, n_fine, 3): one batched call


def chamfer(a: jax.Array, b: jax.Array) -> jax.Array:
    """Symmetric mean squared nearest-neighbour distance between point sets `(..., n, 3)` and `(..., m, 3)`."""
    d = (jnp.sum(a * a, axis=-1)[..., :, None] + jnp.sum(b * b, axis=-1)[..., None, :]
         - 2.0 * jnp.einsum("...nd,...md->...nm", a, b))
    return jnp.mean(jnp.min(d, axis=-1), axis=-1) + jnp.mean(jnp.min(d, axis=-2), axis=-1)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", nargs="?", default="out")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--points", type=int, default=734, help="target points per shape (at most 734)")
    parser.add_argument("--smoke", action="store_true", help="a few steps on few points (for tests)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.steps, args.points = 3, 200
    out = pathlib.Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)

    mesh, cage = ccjax.bundled_cage("spot")
    sub = ccjax.Subdivide(mesh, levels=1, sharpness=False)  # trained through: 734 points per shape
    show = ccjax.Subdivide(mesh, levels=2, sharpness=False)  # targets and pictures
    rest = np.asarray(cage) - np.asarray(cage).mean(0)
    shapes = deformations(rest)
    names = list(shapes)
    rng = np.random.default_rng(0)
    # Targets: unordered point clouds, the level-1 points of each deformed cage (a stand-in for scans).
    dense = [np.asarray(show(jnp.asarray(c, jnp.float32))) for c in shapes.values()]
    clouds = [np.asarray(sub(jnp.asarray(c, jnp.float32))) for c in shapes.values()]
    count = min(args.points, len(clouds[0]))
    targets = jnp.asarray(np.stack([c[rng.permutation(len(c))[:count]] for c in clouds]), jnp.float32)

    triangles = jnp.asarray(mesh.triangles())
    model = CageNet(sub, jnp.asarray(rest, jnp.float32), len(names), 8, jax.random.key(0))
    optimiser = optax.adam(3e-3)
    state = optimiser.init(eqx.filter(model, eqx.is_inexact_array))

    @eqx.filter_jit
    def step(model, state):
        def loss(model):
            offsets = model.cages() - model.rest[None]
            smooth = jnp.mean(ccjax.laplacian_energy(offsets, triangles))  # a smooth displacement field
            return jnp.mean(chamfer(model(), targets)) + 1e-3 * smooth

        value, grads = eqx.filter_value_and_grad(loss)(model)
        updates, state = optimiser.update(grads, state, eqx.filter(model, eqx.is_inexact_array))
        return eqx.apply_updates(model, updates), state, value

    history, start = [], time.perf_counter()
    for _ in range(args.steps):
        model, state, value = step(model, state)
        history.append(float(value))
    elapsed = time.perf_counter() - start
    fine = np.asarray(model())
    final = np.asarray(chamfer(jnp.asarray(fine), targets))
    initial = np.asarray(chamfer(sub(jnp.broadcast_to(jnp.asarray(rest, jnp.float32), (len(names),) + rest.shape)),
                                 targets))
    print(f"{args.steps} steps in {elapsed:.1f} s (compile included); Chamfer per shape "
          + ", ".join(f"{n} {a:.2e} -> {b:.2e}" for n, a, b in zip(names, initial, final)))

    plt = pyplot()
    figure = plt.figure(figsize=(3.2 * len(names), 6.4))
    for k, name in enumerate(names):
        ax = figure.add_subplot(2, len(names), k + 1)
        draw(ax, dense[k], np.asarray(show.faces), colour=(0.6, 0.6, 0.65), extent=1.0,
             title=f"target: {name} ({count} points)")
        ax = figure.add_subplot(2, len(names), len(names) + k + 1)
        draw(ax, np.asarray(show(model.cages()[k])), np.asarray(show.faces), extent=1.0,
             title=f"predicted (Chamfer {final[k]:.1e})")
    figure.savefig(out / "learn_cages.png", dpi=100, bbox_inches="tight")
    plt.close(figure)
    print(f"wrote {out / 'learn_cages.png'}")
    return {"steps": args.steps, "seconds": elapsed, "initial": initial.tolist(), "final": final.tolist()}


if __name__ == "__main__":
    main()
