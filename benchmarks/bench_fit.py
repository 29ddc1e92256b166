"""Time-to-accuracy of cage fitting: `lifted` and `closest_point` against a first-order baseline.

The baseline is the common practice of PyTorch3D-style pipelines: optax Adam on a Chamfer objective between
the densely subdivided cage (level 3 points) and the scan, nearest neighbours recomputed every iteration
(KD-trees), plus a small Laplacian smoothness term. All three run in one process on the same data (Spot's cage
smoothed and perturbed by 2% of the diagonal, points sampled on Spot) from the same start, each after a
warm-up run so that compilation is not timed (compile times are printed separately). The error of every
recorded cage is measured afterwards, outside the timings, as the symmetric RMS distance between its limit
surface and the scan's surface (`ccjax.surface_distance`).

    python benchmarks/bench_fit.py                 # 50,000 points, prints the table
    python benchmarks/bench_fit.py --points 20000 --adam-seconds 60
    python benchmarks/bench_fit.py --scale         # 200,000 points x 5,048-vertex cage: time and peak memory
    python benchmarks/bench_fit.py --first         # first iteration on Spot in a fresh process: compiles, CPU, wall

Needs optax (`pip install 'ccjax[bench]'`).
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

import ccjax

THRESHOLDS = (0.01, 0.003, 0.001, 0.0005)
METHODS = {"lifted": ccjax.Lifted(), "closest_point": ccjax.ClosestPoint()}


def perturbed_start(mesh, positions, diagonal, *, noise=0.02, seed=0):
    from ccjax._fit.regularizers import umbrella_laplacian

    laplacian = umbrella_laplacian(mesh)
    start = positions.copy()
    for _ in range(3):
        start = start - 0.5 * (laplacian @ start)
    rng = np.random.default_rng(seed)
    return start + noise * diagonal * rng.standard_normal(start.shape) / np.sqrt(3.0)


def run_ccjax(mesh, start, points, method, max_steps):
    """`[(seconds since start, cage)]` per iteration (compiled beforehand by a warm-up run)."""
    t = time.perf_counter()
    ccjax.fit_cage(mesh, start, points, METHODS[method], max_steps=1, progress=False)
    compile_time = time.perf_counter() - t
    trace = [(0.0, start.copy())]
    t0 = time.perf_counter()

    def record(iteration, positions, history):
        trace.append((time.perf_counter() - t0, positions.copy()))

    result = ccjax.fit_cage(mesh, start, points, METHODS[method], max_steps=max_steps, progress=False,
                            callback=record)
    return trace, compile_time, result


def run_adam(mesh, start, points, seconds, *, levels=3, learning_rate=2e-3, smoothness=1e-2, records=40):
    """optax Adam on Chamfer(level-`levels` points, scan) + smoothness, in normalised coordinates."""
    import jax
    import jax.numpy as jnp
    import optax
    from scipy.spatial import cKDTree

    from ccjax._fit.regularizers import umbrella_laplacian

    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, diagonal = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
    targets = (points - centre) / diagonal
    op = ccjax.subdivision_operator(mesh, levels=levels)
    laplacian = ccjax.StencilOperator.from_scipy(umbrella_laplacian(ccjax.hierarchy(mesh, levels).mesh))
    target_tree = cKDTree(targets)
    device_targets = jnp.asarray(targets, jnp.float32)

    def loss_fn(P, nearest_of_target, nearest_of_point):
        q = op(P)
        forward = jnp.mean(jnp.sum((device_targets - q[nearest_of_target]) ** 2, axis=1))
        backward = jnp.mean(jnp.sum((q - device_targets[nearest_of_point]) ** 2, axis=1))
        return forward + backward + smoothness * jnp.mean(jnp.sum(laplacian(q) ** 2, axis=1))

    optimizer = optax.adam(learning_rate)

    @jax.jit
    def step(P, state, nearest_of_target, nearest_of_point):
        loss, grad = jax.value_and_grad(loss_fn)(P, nearest_of_target, nearest_of_point)
        updates, state = optimizer.update(grad, state, P)
        return optax.apply_updates(P, updates), state, loss

    def neighbours(P):
        q = np.asarray(op(P))
        nearest_of_target = cKDTree(q).query(targets, workers=-1)[1]
        nearest_of_point = target_tree.query(q, workers=-1)[1]
        return jnp.asarray(nearest_of_target), jnp.asarray(nearest_of_point)

    P = jnp.asarray((start - centre) / diagonal, jnp.float32)
    state = optimizer.init(P)
    t = time.perf_counter()
    jax.block_until_ready(step(P, state, *neighbours(P)))  # compile
    compile_time = time.perf_counter() - t
    trace = [(0.0, start.copy())]
    t0 = time.perf_counter()
    iteration, last = 0, 0.0
    while time.perf_counter() - t0 < seconds:
        P, state, _ = step(P, state, *neighbours(P))
        iteration += 1
        now = time.perf_counter() - t0
        if now - last >= seconds / records or now >= seconds:
            P.block_until_ready()
            trace.append((time.perf_counter() - t0, centre + diagonal * np.asarray(P, dtype=np.float64)))
            last = now
    return trace, compile_time, iteration


def errors_of(trace, mesh, points, surface):
    return [ccjax.surface_distance(mesh, P, points, surface, levels=4, n_samples=20000).relative()["rms"]
            for _, P in trace]


def time_to(trace, errors, threshold):
    for (t, _), e in zip(trace, errors):
        if e <= threshold:
            return t
    return None


def fmt_time(t):
    return "-" if t is None else f"{t:.1f} s"


def accuracy_table(args):
    _, surface = ccjax.bundled_scan("spot")
    points = ccjax.sample_surface(surface, args.points, seed=2)
    mesh, cage = ccjax.bundled_cage("spot")
    diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    start = perturbed_start(mesh, cage, diagonal)
    print(f"Spot: {mesh.n_vertices}-vertex cage, {len(points):,} target points; start "
          f"{ccjax.surface_distance(mesh, start, points, surface)}", flush=True)

    rows = {}
    for method in METHODS:
        trace, compile_time, result = run_ccjax(mesh, start, points, method, args.max_steps)
        rows[method] = (trace, compile_time, f"{result.n_iterations} iterations, {result.message.split(':')[0]}")
        print(f"  {method}: {rows[method][2]} in {trace[-1][0]:.1f} s (+{compile_time:.1f} s compile)", flush=True)
    trace, compile_time, iterations = run_adam(mesh, start, points, args.adam_seconds)
    rows["adam (Chamfer)"] = (trace, compile_time, f"{iterations} iterations")
    print(f"  adam: {iterations} iterations in {trace[-1][0]:.1f} s (+{compile_time:.1f} s compile)", flush=True)

    errors = {name: errors_of(row[0], mesh, points, surface) for name, row in rows.items()}
    adam_final = errors["adam (Chamfer)"][-1]
    adam_time = time_to(rows["adam (Chamfer)"][0], errors["adam (Chamfer)"], adam_final)
    header = ["method", "final RMS", "final time"] + [f"to {100 * t:g}%" for t in THRESHOLDS] + [
        f"to adam's final {100 * adam_final:.3f}%", "speed-up vs adam", "compile"]
    lines = []
    for name, (trace, compile_time, note) in rows.items():
        e = errors[name]
        reach = time_to(trace, e, adam_final)
        speedup = "-" if reach is None or adam_time is None else f"{adam_time / max(reach, 1e-9):.1f}x"
        lines.append([name, f"{100 * e[-1]:.4f}%", fmt_time(trace[-1][0])]
                     + [fmt_time(time_to(trace, e, t)) for t in THRESHOLDS]
                     + [fmt_time(reach), speedup, f"{compile_time:.1f} s"])
    widths = [max(len(str(x)) for x in column) for column in zip(header, *lines)]
    print()
    print("Symmetric RMS surface distance (% of the bounding-box diagonal) against wall time, compile excluded:")
    for line in [header, ["-" * w for w in widths]] + lines:
        print("  ".join(str(x).rjust(w) for x, w in zip(line, widths)))
    print()
    print("Curves (seconds: RMS % of diagonal):")
    for name, (trace, _, _) in rows.items():
        step = max(1, len(trace) // 12)
        curve = ", ".join(f"{t:.1f}: {100 * e:.3f}" for (t, _), e in list(zip(trace, errors[name]))[::step])
        print(f"  {name}: {curve}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({name: {"time": [t for t, _ in rows[name][0]], "rms": errors[name]} for name in rows}, handle)


def scale_child(n_points, n, method, steps):
    """Runs one large fit and prints a JSON line (run in a subprocess so its peak memory is its own)."""
    mesh, sphere = ccjax.sphere_cage(n)
    x, y, z = sphere.T
    target_cage = sphere * (1 + 0.15 * np.sin(3 * x) * np.cos(2 * y) + 0.1 * z**2)[:, None]
    points = ccjax.sample_surface(ccjax.limit_surface_mesh(mesh, target_cage, levels=3), n_points, seed=0)
    t = time.perf_counter()
    result = ccjax.fit_cage(mesh, sphere, points, METHODS[method], max_steps=steps, progress=False)
    elapsed = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"method": method, "vertices": mesh.n_vertices, "points": len(points), "seconds": elapsed,
                      "first_iteration": result.history.time[1], "per_iteration": float(np.mean(result.history.step_time[2:])),
                      "rms": result.rms / result.diagonal, "start_rms": result.history.rms[0] / result.diagonal,
                      "peak_mb": peak, "iterations": result.n_iterations}))


def scale_table(args):
    print(f"Scale: {args.scale_points:,} points, quad-sphere cage n={args.scale_n} "
          f"({6 * args.scale_n**2 + 2} vertices), {args.scale_steps} iterations, each method in its own process")
    for method in METHODS:
        out = subprocess.run(
            [sys.executable, __file__, "--scale-child", method, str(args.scale_points), str(args.scale_n),
             str(args.scale_steps)], capture_output=True, text=True, env=dict(os.environ), check=False,
        )
        line = [x for x in out.stdout.splitlines() if x.startswith("{")]
        if out.returncode or not line:
            print(f"  {method}: failed\n{out.stderr[-2000:]}")
            continue
        r = json.loads(line[-1])
        print(f"  {method}: {r['seconds']:.1f} s for {r['iterations']} iterations (first, with compile: "
              f"{r['first_iteration']:.1f} s; then {r['per_iteration']:.1f} s each), RMS "
              f"{100 * r['start_rms']:.3f}% -> {100 * r['rms']:.4f}% of diagonal, peak memory {r['peak_mb']:.0f} MB")


def first_child(method):
    """One iteration of `method` on Spot in this fresh process; prints a JSON line (compiles counted)."""
    import jax

    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **_: compiles.append(duration)
        if event == "/jax/core/compile/backend_compile_duration" else None)
    mesh, cage = ccjax.bundled_cage("spot")
    points, _ = ccjax.bundled_scan("spot")
    cpu, wall = time.process_time(), time.perf_counter()
    result = ccjax.fit_cage(mesh, cage, points, METHODS[method], max_steps=1, progress=False)
    print(json.dumps({"method": method, "wall": time.perf_counter() - wall, "cpu": time.process_time() - cpu,
                      "compiles": len(compiles), "backend": sum(compiles), "compile_time": result.compile_time,
                      "points": len(points), "vertices": mesh.n_vertices}))


def first_table(args):
    print("First fit iteration on Spot in a fresh process (fit_cage(..., max_steps=1), bundled scan points), "
          f"load average {os.getloadavg()[0]:.1f}")
    for method in METHODS:
        out = subprocess.run([sys.executable, __file__, "--first-child", method], capture_output=True, text=True,
                             env=dict(os.environ), check=False)
        line = [x for x in out.stdout.splitlines() if x.startswith("{")]
        if out.returncode or not line:
            print(f"  {method}: failed\n{out.stderr[-2000:]}")
            continue
        r = json.loads(line[-1])
        print(f"  {method}: {r['wall']:.2f} s wall, {r['cpu']:.2f} s CPU (all threads), {r['compiles']} XLA "
              f"compiles taking {r['backend']:.2f} s ({r['compile_time']:.2f} s tracing, lowering and compiling)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=50_000)
    parser.add_argument("--max-steps", type=int, default=40)
    parser.add_argument("--adam-seconds", type=float, default=120.0)
    parser.add_argument("--json", default=None, help="also write the curves as JSON")
    parser.add_argument("--scale", action="store_true", help="only the 200k-point x 5k-vertex scale run")
    parser.add_argument("--scale-points", type=int, default=200_000)
    parser.add_argument("--scale-n", type=int, default=29)
    parser.add_argument("--scale-steps", type=int, default=4)
    parser.add_argument("--scale-child", nargs=4, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--first", action="store_true", help="only the first iteration on Spot, fresh processes")
    parser.add_argument("--first-child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.first_child:
        return first_child(args.first_child)
    if args.first:
        return first_table(args)
    if args.scale_child:
        method, n_points, n, steps = args.scale_child
        return scale_child(int(n_points), int(n), method, int(steps))
    if args.scale:
        return scale_table(args)
    accuracy_table(args)


if __name__ == "__main__":
    main()
