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


@pytest.mark.parametrize("bad", [-1, 2**31, 1.5, True, "1"])
def test_bad_keep_bytes_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="keep_bytes"):
        ccjax.reuse_freed_memory(bad)
