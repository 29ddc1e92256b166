"""`ccjax.reuse_freed_memory`: applied on glibc (in a child process: it is process-wide), checked arguments,
and results unchanged."""

import platform
import subprocess
import sys

import numpy as np
import pytest

import ccjax

CHILD = """
import numpy as np, jax, jax.numpy as jnp, ccjax
jax.config.update("jax_enable_x64", True)
mesh, x = ccjax.bundled_cage("spot")
op = ccjax.subdivision_operator(mesh, levels=2, dtype=np.float64)
before = np.asarray(op(jnp.asarray(x)))
applied = ccjax.reuse_freed_memory()
big = [np.ones(8 << 20) for _ in range(3)]  # 64 MB blocks: from the heap now, freed into it
del big
after = np.asarray(op(jnp.asarray(x)))
print(applied, np.array_equal(before, after))
"""


def test_applied_on_glibc_and_results_unchanged():
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True, timeout=300)
    applied, same = out.stdout.split()
    glibc = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    assert applied == str(glibc)
    assert same == "True"


FAULTS = """
import resource, jax, jax.numpy as jnp, ccjax
applied = ccjax.reuse_freed_memory()
double = jax.jit(lambda x: x * 2.0)
x = jnp.ones((16 << 20,), jnp.float32)  # 64 MB in and out: above glibc's largest mmap threshold
faults = []
for _ in range(20):
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    jax.block_until_ready(double(x))
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start)
print(applied, sum(count < 1000 for count in faults[-10:]))
"""


@pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="the setting exists on glibc only"
)
def test_large_outputs_are_not_faulted_in_on_every_call():
    """A 64 MB output is 16,384 pages. Without `M_ARENA_MAX = 1` XLA's worker threads got it from an arena that
    glibc unmaps when empty, so every call faulted all of them in again (measured: 16,385 faults per call). With
    it, the heap settles after 3-10 calls (until freed blocks line up) and then calls are served from it, with a
    rare call that grows it again: most of the last 10 of 20 calls fault nothing."""
    out = subprocess.run([sys.executable, "-c", FAULTS], capture_output=True, text=True, check=True, timeout=300)
    applied, served = out.stdout.split()
    assert applied == "True"
    assert int(served) >= 5


@pytest.mark.parametrize("bad", [-1, 2**31, 1.5, True, "1"])
def test_bad_keep_bytes_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="keep_bytes"):
        ccjax.reuse_freed_memory(bad)
