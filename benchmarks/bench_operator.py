"""Subdivision operator: apply, reverse mode, build, first-call latency, memory and scaling.

Run: `python benchmarks/bench_operator.py [--quick] [--no-blender]`; `benchmarks/RESULTS.md` keeps the last full
run. Every ratio compares timings taken in the same process: best of several runs after a warm-up, wall clock
(`ms`) and, because the machine may be shared, process CPU time as well (`cpu ms`: the mean over the runs, both
XLA threads counted, scipy is single-threaded). Load average and machine are printed first. Sections:

1. **Apply**: the 200x200 quad torus (40,000 quads; 33.6M composite weights at level 3), an icosphere and a
   creased cage: ccjax forward and VJP against scipy CSR (the composite matrix, float32 and float64) and a naive
   JAX kernel (gather every composite entry, `segment_sum`), and Blender's OpenSubdiv when bpy is importable.
   `f64/f32 cpu` compares each side's float64 and float32 CPU times: ccjax streams its tables and points, so
   float64 costs it about twice float32 (points twice the bytes), while scipy's CSR product costs about the
   same in both (its float32 is no faster), so `f64 fwd/scipy` is higher than `fwd/scipy`.
2. **Build**: refinement + device tables for the torus and for Spot's cage at level 3, in this process and
   (Spot) first in a fresh process.
3. **First-call latency** (fresh processes, without and with JAX's persistent compilation cache): import, first
   `op(x)` and first gradient on Spot level 3 (the operator passed to `jit` as an argument, and closed over),
   `LimitEvaluator` build and first evaluation, one fit iteration; wall and process CPU seconds and the number of
   XLA compiles of each step.
4. **Memory**: peak resident memory of level 4 on a 100,000-face cage (build, apply, VJP) in a fresh process.
5. **Scaling**: build (first at its size, and warm: the best of two more), apply and VJP at level 3 for 10k, 40k
   and 160k faces.
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

import ccjax
from _common import ROOT, SHARED, blender_times, machine_line, print_table, torus


def timed(fn, *, repeats: int = 7, warmup: int = 1) -> tuple[float, float]:
    """`(wall, cpu)`: best wall time and mean process CPU time of `fn()` in seconds (JAX results blocked on).

    The CPU time is the mean over all repeats, not the best single one: the kernel brings the CPU time of threads
    running on other cores up to date only now and then, so the CPU time of one short call (XLA's worker threads)
    reads low, down to 4% of the wall time for a 0.9 ms call."""
    for _ in range(warmup):
        jax.block_until_ready(fn())
    wall = float("inf")
    c = time.process_time()
    for _ in range(repeats):
        w = time.perf_counter()
        jax.block_until_ready(fn())
        wall = min(wall, time.perf_counter() - w)
    return wall, (time.process_time() - c) / repeats


def load() -> str:
    with open("/proc/loadavg") as f:
        return "load average " + " ".join(f.read().split()[:3])


def naive_apply(matrix, n_out):
    """The composite matrix as a naive JAX kernel: gather every entry, multiply, `segment_sum` by row."""
    coo = matrix.tocoo()
    rows, cols, weights = (jnp.asarray(a) for a in (coo.row, coo.col, coo.data))

    @jax.jit
    def apply(x):
        return jax.ops.segment_sum(weights[:, None] * x[cols], rows, num_segments=n_out, indices_are_sorted=True)

    return apply


# ------------------------------------------------------------------------------------------------- 1. apply

_APPLY = jax.jit(lambda o, x: o(x))
_VJP = jax.jit(lambda o, x, c: jax.vjp(o, x)[1](c)[0])


def build_and_apply(mesh, positions, levels: int, repeats: int):
    """`(op, build s, forward (wall, cpu), VJP (wall, cpu))` of `levels` levels of `mesh`, float32."""
    start = time.perf_counter()
    op = ccjax.subdivision_operator(mesh, levels=levels)
    build = time.perf_counter() - start
    x = jnp.asarray(positions, jnp.float32)
    cotangent = jnp.ones((op.shape[0], 3), jnp.float32)
    fwd = timed(lambda: _APPLY(op, x), repeats=repeats)
    bwd = timed(lambda: _VJP(op, x, cotangent), repeats=repeats)
    return op, build, fwd, bwd



def bench_apply(name, mesh, positions, levels_list, repeats, with_blender):
    rows = []
    for levels in levels_list:
        op, build, fwd, bwd = build_and_apply(mesh, positions, levels, repeats)
        x = jnp.asarray(positions, jnp.float32)
        composite = op.to_scipy()
        matrix, host = composite.astype(np.float32), np.asarray(positions, np.float32)
        scipy_fwd = timed(lambda: matrix @ host, repeats=repeats)
        naive = naive_apply(matrix, op.shape[0])
        naive_fwd = timed(lambda: naive(x), repeats=repeats)
        del naive
        with jax.enable_x64(True):
            op64 = ccjax.subdivision_operator(mesh, levels=levels, dtype=np.float64)
            x64 = jnp.asarray(positions, jnp.float64)
            fwd64 = timed(lambda: _APPLY(op64, x64), repeats=repeats)
            del op64
        host64 = np.asarray(positions, np.float64)
        scipy64 = timed(lambda: composite @ host64, repeats=repeats)
        blender = blender_times(positions, mesh.faces_list(), levels, mesh.boundary) if with_blender else None
        rows.append([
            levels, op.shape[0], composite.nnz, op.composite.nnz, build, fwd[0] * 1e3, fwd[1] * 1e3,
            scipy_fwd[0] * 1e3, fwd[0] / scipy_fwd[0], fwd[1] / scipy_fwd[1], naive_fwd[0] * 1e3,
            fwd[0] / naive_fwd[0], bwd[0] * 1e3, bwd[0] / fwd[0], bwd[1] / fwd[1], fwd64[0] * 1e3,
            scipy64[0] * 1e3, fwd64[0] / scipy64[0], fwd64[1] / fwd[1], scipy64[1] / scipy_fwd[1],
            "n/a" if blender is None else f"{blender[0]:.3g} s / {blender[1] * 1e3:.3g} ms",
        ])
        del op, composite, matrix
    print_table(
        f"{name}: {mesh.n_vertices} control points, {mesh.n_faces} faces ({load()})",
        ["level", "rows", "composite nnz", "table entries", "build s", "fwd ms", "fwd cpu ms", "scipy ms",
         "fwd/scipy", "cpu/scipy", "naive jax ms", "fwd/naive", "vjp ms", "vjp/fwd", "vjp/fwd cpu",
         "f64 fwd ms", "f64 scipy ms", "f64 fwd/scipy", "f64/f32 cpu", "scipy f64/f32 cpu",
         "blender first / update"],
        rows,
    )


# ------------------------------------------------------------------------------------------------- 2. build


def bench_build(repeats):
    faces, _ = torus(200, 200)
    cases = [("torus 200x200", ccjax.Mesh(faces), 3), ("Spot", ccjax.bundled_cage("spot")[0], 3)]
    rows = []
    for name, mesh, levels in cases:
        times, cpus = [], []
        for _ in range(repeats):
            fresh = ccjax.Mesh(mesh.face_verts.reshape(-1, 4)) if name.startswith("torus") else mesh
            w, c = time.perf_counter(), time.process_time()
            op = ccjax.subdivision_operator(fresh, levels=levels)
            times.append(time.perf_counter() - w)
            cpus.append(time.process_time() - c)
            del op
        hierarchy = timed(lambda: ccjax.hierarchy(mesh, levels).meshes[-1].face_verts, repeats=2, warmup=0)
        rows.append([name, levels, times[0], min(times), min(cpus), hierarchy[0]])
    print_table(
        f"build: refinement + device tables of subdivision_operator(mesh, levels) ({load()})",
        ["mesh", "level", "first s", "best s", "best cpu s", "hierarchy only s"],
        rows,
    )


# ------------------------------------------------------------------------------------ 3. first-call latency

FRESH = r"""
import json, sys, time
t0 = time.perf_counter()
import jax, jax.numpy as jnp, equinox  # ccjax imports these on first use; timed apart
import ccjax
out = {"import s": time.perf_counter() - t0}
compiles = []  # XLA compiles (jax.monitoring), counted per step
jax.monitoring.register_event_duration_secs_listener(
    lambda name, seconds, **kw: compiles.append(seconds) if name == "/jax/core/compile/backend_compile_duration" else None)
mesh, positions = ccjax.bundled_cage("spot")
x = jax.device_put(positions.astype("float32"))
what = sys.argv[1]


def step(name, fn):
    n, t, c = len(compiles), time.perf_counter(), time.process_time()
    result = fn()
    jax.block_until_ready(result)
    out[name + " s"], out[name + " cpu s"] = time.perf_counter() - t, time.process_time() - c
    out[name + " compiles"] = len(compiles) - n
    return result


if what == "operator":
    op = step("first build", lambda: ccjax.subdivision_operator(mesh, levels=3))
    op = step("second build", lambda: ccjax.subdivision_operator(mesh, levels=3))
    step("first op(x)", lambda: op(x))
    step("second op(x)", lambda: op(x))
    grad = jax.jit(jax.grad(lambda p, o: jnp.sum(o(p) ** 2)))  # the operator as an argument (its tables too)
    step("first grad", lambda: grad(x, op))
    closed = jax.jit(jax.grad(lambda p: jnp.sum(op(p) ** 2)))  # closed over: the tables become constants
    step("first grad (closure)", lambda: closed(x))
elif what == "evaluator":
    import numpy as np
    rng = np.random.default_rng(0)
    chart = jax.device_put(rng.integers(0, mesh.n_ptex_faces, 1000).astype("int32"))
    u, v = (jax.device_put(rng.random(1000).astype("float32")) for _ in range(2))
    ev = step("build", lambda: ccjax.LimitEvaluator(mesh))
    step("first eval", lambda: ev(x, chart, u, v))
    step("second eval", lambda: ev(x, chart, u, v))
elif what == "fit":
    points, _ = ccjax.bundled_scan("spot-points")


    def fit():
        ccjax.fit_cage(mesh, positions, points[:5000], max_steps=1, progress=False, throw=False)

    step("first fit iteration", fit)
print(json.dumps(out))
"""


def fresh_process(what: str, cache_dir: str | None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if cache_dir is not None:
        env.update(JAX_COMPILATION_CACHE_DIR=cache_dir, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                   JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    result = subprocess.run([sys.executable, "-c", FRESH, what], capture_output=True, text=True, env=env, cwd=ROOT)
    if result.returncode != 0:
        return {"error": result.stderr.strip().splitlines()[-1] if result.stderr.strip() else "failed"}
    return json.loads(result.stdout.strip().splitlines()[-1])


def bench_latency(with_fit):
    rows = []
    kinds = ["operator", "evaluator"] + (["fit"] if with_fit else [])
    with tempfile.TemporaryDirectory() as cache:
        for label, cache_dir in [("no cache", None), ("cache, cold", cache), ("cache, warm", cache)]:
            for what in kinds:
                result = fresh_process(what, cache_dir)
                rows.append([what, label, ", ".join(f"{k} {v:.3g}" if isinstance(v, (int, float)) else f"{k}: {v}"
                                                   for k, v in result.items())])
    print_table(
        f"first-call latency on Spot's cage, fresh processes ({load()}); the operator is level 3",
        ["what", "persistent cache", "seconds"],
        rows,
    )


# ------------------------------------------------------------------------------------------------ 4. memory

REUSE = [False]  # --reuse-memory: the memory child applies it too, first

MEMORY = r"""
import json, sys, time
sys.path.insert(0, sys.argv[3])
import jax, jax.numpy as jnp, numpy as np
import ccjax
from _common import torus
n, levels = int(sys.argv[1]), int(sys.argv[2])
if sys.argv[4] == "1":  # first: XLA's worker threads attach to a malloc arena when they first allocate
    ccjax.reuse_freed_memory()
faces, positions = torus(n, n)
mesh = ccjax.Mesh(faces)
def peak():  # VmHWM: the high-water mark of this process (ru_maxrss would include the parent's before exec)
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM")) / 2**20
base = peak()
t = time.perf_counter(); op = ccjax.subdivision_operator(mesh, levels=levels); build = time.perf_counter() - t
after_build = peak()
x = jax.device_put(positions.astype(np.float32))
apply = jax.jit(lambda o, x: o(x))
vjp = jax.jit(lambda o, x, c: jax.vjp(o, x)[1](c)[0])
y = apply(op, x).block_until_ready()
t = time.perf_counter(); y = apply(op, x).block_until_ready(); fwd = time.perf_counter() - t
g = vjp(op, x, y).block_until_ready()
t = time.perf_counter(); g = vjp(op, x, y).block_until_ready(); bwd = time.perf_counter() - t
print(json.dumps(dict(faces=mesh.n_faces, rows=op.shape[0], entries=op.composite.nnz + op.composite.t_nnz,
                      build=build, fwd=fwd, bwd=bwd, base=base, after_build=after_build, peak=peak())))
"""


def bench_memory(n: int, levels: int):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    result = subprocess.run([sys.executable, "-c", MEMORY, str(n), str(levels), str(ROOT / "benchmarks"), str(int(REUSE[0]))],
                            capture_output=True, text=True, env=env, cwd=ROOT)
    if result.returncode != 0:
        print(f"\nmemory: level {levels} on a {n}x{n} torus failed: {result.stderr.strip()[-500:]}")
        return
    r = json.loads(result.stdout.strip().splitlines()[-1])
    print_table(
        f"memory: level {levels} on a {n}x{n} torus cage, fresh process, peak resident memory"
        + (", reuse_freed_memory() first" if REUSE[0] else "") + f" ({load()})",
        ["faces", "rows", "table entries (fwd + rev)", "build s", "fwd s", "vjp s", "GB after import",
         "GB after build", "peak GB"],
        [[r["faces"], r["rows"], r["entries"], r["build"], r["fwd"], r["bwd"], r["base"], r["after_build"],
          r["peak"]]],
    )


# ----------------------------------------------------------------------------------------------- 5. scaling


def bench_scaling(sizes, levels, repeats):
    """Build (first at its size in this process, and the best of two more), apply and VJP per face.

    The first build of a larger size than any before pays first-touch page faults of its fresh arrays (the
    allocator has no freed pages of that size to reuse yet); later builds of the same size do not."""
    rows, first = [], None
    for n in sizes:
        faces, positions = torus(n, n)
        mesh = ccjax.Mesh(faces)
        op, build_first, fwd, bwd = build_and_apply(mesh, positions, levels, repeats)
        del op
        again = []
        for _ in range(2):
            start = time.perf_counter()
            op = ccjax.subdivision_operator(ccjax.Mesh(faces), levels=levels)
            again.append(time.perf_counter() - start)
            del op
        build = min(again)
        per_face = [build / mesh.n_faces * 1e9, fwd[0] / mesh.n_faces * 1e9, bwd[0] / mesh.n_faces * 1e9]
        first = first or per_face
        rows.append([mesh.n_faces, 4 ** levels * mesh.n_faces, build_first, build, fwd[0] * 1e3, fwd[1] * 1e3,
                     bwd[0] * 1e3, *per_face, " / ".join(f"{a / b:.2f}" for a, b in zip(per_face, first))])
    print_table(
        f"scaling: tori at level {levels} ({load()}); per-face times relative to the first row (1.00 = linear)",
        ["faces", "level faces", "first build s", "build s", "fwd ms", "fwd cpu ms", "vjp ms", "build ns/face",
         "fwd ns/face", "vjp ns/face", "relative build / fwd / vjp"],
        rows,
    )


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true",
                        help="torus level 3 and Spot only, fewer repeats, smaller memory and scaling runs, no fit")
    parser.add_argument("--no-blender", action="store_true")
    parser.add_argument("--reuse-memory", action="store_true",
                        help="ccjax.reuse_freed_memory() first (this process: apply, build, scaling)")
    parser.add_argument("--only", default=None, help="comma-separated sections: apply,build,latency,memory,scaling")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    sections = set(args.only.split(",")) if args.only else {"apply", "build", "latency", "memory", "scaling"}
    print(machine_line())
    reused = ccjax.reuse_freed_memory() if args.reuse_memory else False
    REUSE[0] = reused
    print(f"devices: {', '.join(str(d) for d in jax.devices())}; {load()}; reuse_freed_memory: {reused}")
    if "apply" in sections:
        bench_all_apply(args, repeats)
    if "build" in sections:
        bench_build(repeats=2 if args.quick else 4)
    if "latency" in sections:
        bench_latency(with_fit=not args.quick)
    if "memory" in sections:
        bench_memory(158 if args.quick else 316, 4)  # 25k or 100k faces
    if "scaling" in sections:
        bench_scaling([100, 200] if args.quick else [100, 200, 400], 3, repeats)


def bench_all_apply(args, repeats):
    faces, positions = torus(200, 200)
    with_blender = not (args.quick or args.no_blender)
    bench_apply("torus 200x200 (40,000 quads)", ccjax.Mesh(faces), positions, [3] if args.quick else [1, 2, 3],
                repeats, with_blender)
    if not args.quick:
        mesh, points = ccjax.from_trimesh(trimesh.creation.icosphere(5))
        bench_apply("icosphere(5) (20,480 triangles)", mesh, points, [3], repeats, with_blender)
        car = SHARED / "opensubdiv" / "catmark_car.obj"
        if car.exists():
            mesh, points = ccjax.load_obj(car)
            bench_apply("catmark_car (creased, 1,575 quads)", mesh, points, [3], repeats, with_blender)
    mesh, points = ccjax.bundled_cage("spot")
    bench_apply("Spot", mesh, points, [3], repeats, with_blender)


if __name__ == "__main__":
    main()
