"""`_layers/sharding.py`: batches split over 4 host devices (a subprocess: the device count is fixed when
JAX starts) equal the single-device results; on one device `batch_map` is a plain map."""

import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import shape

import ccjax

ROOT = pathlib.Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json, os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np, equinox as eqx
sys.path.insert(0, sys.argv[1])
import ccjax
from helpers import shape

out = {"devices": len(jax.devices())}
err = lambda a, b: float(jnp.max(jnp.abs(jnp.asarray(a) - jnp.asarray(b))))
mesh, positions = shape("chaikin2")
sub = ccjax.Subdivide(mesh, levels=2)
rng = np.random.default_rng(0)
cages = jnp.asarray(positions[None] + 0.05 * rng.normal(size=(6,) + positions.shape))  # 6: padded to 8
refine = ccjax.batch_map(lambda layer, x: layer(x), in_axes=(None, 0))
out["cages"] = err(refine(sub, cages), sub(cages))
placed = ccjax.shard_batch(cages[:4])
out["placed_spec"] = str(placed.sharding.spec)
fine = eqx.filter_jit(lambda layer, x: layer(x))(sub, placed)
out["named_sharding"] = err(fine, sub(cages[:4]))
out["out_spec"] = str(fine.sharding.spec)
w = jnp.asarray(rng.normal(size=(6, sub.n_fine, 3)))
grad = jax.grad(lambda x: jnp.sum(w * refine(sub, x)))(cages)
out["grad_cages"] = err(grad, jax.grad(lambda x: jnp.sum(w * sub(x)))(cages))
# one cage, many sharpness vectors; and the gradient with respect to a replicated sharpness
s = jnp.asarray(rng.uniform(0.2, 2.8, (5, mesh.n_edges)))
sharp = ccjax.batch_map(lambda x, s: sub(x, edge_sharpness=s), in_axes=(None, 0))
out["sharpness_batch"] = err(sharp(cages[0], s), sub(cages[0], edge_sharpness=s))
loss = lambda f: lambda e: jnp.sum(w * f(e))
over_cages = ccjax.batch_map(lambda x, e: sub(x, edge_sharpness=e), in_axes=(0, None))
g_sharded = jax.grad(loss(lambda e: over_cages(cages, e)))(s[0])
g_plain = jax.grad(loss(lambda e: sub(cages, edge_sharpness=e)))(s[0])
out["grad_sharpness"] = err(g_sharded, g_plain) / float(jnp.max(jnp.abs(g_plain)))
# one fit's points, split over the devices
cube, cube_x = shape("cube")
surf = ccjax.LimitSurface(cube, levels=1, sharpness=False)
chart, u, v = rng.integers(0, 6, 30), rng.random(30), rng.random(30)
evaluate = ccjax.batch_map(lambda s, x, c, a, b: s.evaluate(x, c, a, b).du, in_axes=(None, None, 0, 0, 0))
out["points"] = err(evaluate(surf, jnp.asarray(cube_x), chart, u, v), surf.evaluate(cube_x, chart, u, v).du)
try:
    ccjax.shard_batch(jnp.ones(3))
except ccjax.InputError as error:
    out["uneven"] = str(error)
print(json.dumps(out))
"""


def test_sharded_equals_single_device_on_four_host_devices():
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    result = subprocess.run([sys.executable, "-c", SCRIPT, str(ROOT / "tests")], capture_output=True, text=True,
                            cwd=ROOT, env=env, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["devices"] == 4
    assert "'batch'" in out["placed_spec"] and "'batch'" in out["out_spec"]
    assert "does not split over 4 devices" in out["uneven"]
    for key in ("cages", "named_sharding", "grad_cages", "sharpness_batch", "grad_sharpness", "points"):
        assert out[key] < 1e-12, (key, out[key])


def test_batch_map_on_one_device_and_its_errors():
    mesh, positions = shape("cube")
    sub = ccjax.Subdivide(mesh, levels=1, sharpness=False)
    x = jnp.asarray(np.stack([positions, 2 * positions]), jnp.float32)
    one = ccjax.batch_mesh(jax.devices()[:1])
    refine = ccjax.batch_map(lambda layer, x: layer(x), in_axes=(None, 0), mesh=one)
    np.testing.assert_allclose(np.asarray(refine(sub, x)), np.asarray(sub(x)), atol=1e-6)
    with pytest.raises(ccjax.InputError, match="in_axes has 1 entries for 2 arguments"):
        ccjax.batch_map(lambda a, b: a, in_axes=(0,), mesh=one)(x, x)
    with pytest.raises(ccjax.InputError, match="one common leading size"):
        ccjax.batch_map(lambda a, b: a, mesh=one)(x, x[:1])
