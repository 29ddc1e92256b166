"""Shape optimisation through the limit surface: Spot's cage moved by optax to minimise the area of its
Catmull-Clark limit surface at fixed enclosed volume (the isoperimetric problem: the answer is a sphere).

`ccjax.LimitSurface(mesh, levels=2)` maps the cage to points on the limit surface (the level-2 vertices pushed
to the limit), whose quad mesh `surf.faces` gives a differentiable area and volume; the whole step is one
`jit`-compiled function of the cage. Writes `optimize_shape.png` (before, after, history).

Run: `python examples/optimize_shape.py [out_dir] [--steps N] [--smoke]`.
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
from _render import draw, pyplot  # noqa: E402


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", nargs="?", default="out")
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--levels", type=int, default=2)
    parser.add_argument("--smoke", action="store_true", help="a few steps at level 1 (for tests)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.steps, args.levels = 5, 1
    out = pathlib.Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)

    mesh, cage = ccjax.bundled_cage("spot")
    surf = ccjax.LimitSurface(mesh, levels=args.levels, sharpness=False, evaluator=False)
    x0 = jnp.asarray(cage, jnp.float32)

    def measure(x):
        p = surf(x)
        return ccjax.surface_area(p, surf.faces), ccjax.enclosed_volume(p, surf.faces)

    area0, volume0 = measure(x0)
    triangles = jnp.asarray(mesh.triangles())  # the cage's polygons, for a fairness term on the cage
    bending0 = ccjax.laplacian_energy(x0, triangles)

    def loss(x):
        area, volume = measure(x)
        fairness = 0.05 * ccjax.laplacian_energy(x, triangles) / bending0  # keeps thin parts from folding
        return area / area0 + 10.0 * (volume / volume0 - 1.0) ** 2 + fairness

    optimiser = optax.lbfgs()  # with its zoom line search: no step size to tune

    @jax.jit
    def step(x, state):
        value, grad = jax.value_and_grad(loss)(x)
        updates, state = optimiser.update(grad, state, x, value=value, grad=grad, value_fn=loss)
        return optax.apply_updates(x, updates), state, value

    x, state, history = x0, optimiser.init(x0), []
    start = time.perf_counter()
    for _ in range(args.steps):
        x, state, value = step(x, state)
        history.append(float(value))
    elapsed = time.perf_counter() - start
    area, volume = measure(x)
    # For the volume, a sphere of this area would be the minimum: the isoperimetric quotient is 1 there.
    quotient = lambda a, v: float(36 * np.pi * v**2 / a**3)  # noqa: E731
    result = {"steps": args.steps, "seconds": elapsed, "area": (float(area0), float(area)),
              "volume": (float(volume0), float(volume)), "isoperimetric": (quotient(area0, volume0),
                                                                            quotient(area, volume))}
    print(f"{args.steps} steps in {elapsed:.1f} s (compile included): area {result['area'][0]:.3f} -> "
          f"{result['area'][1]:.3f}, volume {result['volume'][0]:.4f} -> {result['volume'][1]:.4f}, "
          f"isoperimetric quotient {result['isoperimetric'][0]:.3f} -> {result['isoperimetric'][1]:.3f} (sphere: 1)")

    plt = pyplot()
    figure = plt.figure(figsize=(12, 4))
    for k, (name, points) in enumerate([("initial limit surface", x0), ("optimised limit surface", x)]):
        ax = figure.add_subplot(1, 3, k + 1)
        p = np.asarray(surf(points))
        mean = np.asarray(ccjax.face_normals(surf(points), surf.faces))  # colour by normal direction
        draw(ax, p - p.mean(0), np.asarray(surf.faces), values=mean[:, 1], cmap="coolwarm", extent=1.0,
             title=f"{name}\narea {float(measure(points)[0]):.3f}, volume {float(measure(points)[1]):.4f}")
    ax = figure.add_subplot(1, 3, 3)
    ax.plot(history)
    ax.set(xlabel="optax step", ylabel="objective", title="area / area0 + 10 (volume / volume0 - 1)^2 + fairness")
    ax.grid(alpha=0.3)
    figure.savefig(out / "optimize_shape.png", dpi=110, bbox_inches="tight")
    plt.close(figure)
    print(f"wrote {out / 'optimize_shape.png'}")
    return result


if __name__ == "__main__":
    main()
