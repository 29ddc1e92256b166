"""`reuse_freed_memory()`: large arrays from memory the process already holds, not fresh pages on every call.

glibc's `malloc` serves each request above its mmap threshold (at most 32 MB) with fresh pages from the kernel and
returns them on `free`. XLA:CPU allocates the outputs and temporaries of a computation on every call, so a
computation whose arrays pass 32 MB pays the kernel's page faults (zeroing every 4 KB page) on every call: measured
on the 200x200 torus at level 3, the float64 apply (61 MB of output) took 35 ms with them and 16 ms without
(float32, 31 MB: 9.4 ms either way). `reuse_freed_memory` makes `malloc` serve large requests from its heap and
keep up to `keep_bytes` of freed memory for reuse (`mallopt(M_MMAP_MAX, 0)`, `mallopt(M_TRIM_THRESHOLD,
keep_bytes)`), and makes every thread allocate from the main heap (`mallopt(M_ARENA_MAX, 1)`): a worker thread's
arena lives in mmapped heaps of 64 MB that glibc unmaps as soon as they are empty, so memory freed there went back
to the kernel all the same. (Measured on the 400x400 torus at level 3, whose 123 MB output XLA allocates on its
worker threads: without the arena setting 30,000 page faults per call and 92 ms, with it none once the heap has
settled (after 3-10 calls) and 54-58 ms; the default allocator: 45,000 faults and 92-120 ms.) It affects the whole
process (every library's allocations), and the memory stays with the process after its arrays are freed: level 4 of
a 100k-face cage peaked at 5.5 GB with the first version of it against 3.8 GB without (4.7 GB with one arena). So
it is opt-in, for loops of large applies (float64, or outputs above 32 MB). Call it first, before JAX creates any
array: a thread keeps the arena it first allocated from, so once XLA's worker threads have run, a later call does
not reach them (measured: 30,000-45,000 faults per call at 160k faces all the same).
"""

import ctypes
import platform

__all__ = ["reuse_freed_memory"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_M_ARENA_MAX = -8


def reuse_freed_memory(keep_bytes: int = 1 << 30) -> bool:
    """Serve large allocations from the heap and keep up to `keep_bytes` of freed memory (see the module docs).
    Call it first, before JAX creates any array: XLA's worker threads that have allocated already keep their own
    malloc arenas, which this does not change.

    **Arguments:** `keep_bytes`, how much freed memory the heap keeps before it returns any to the system.

    **Returns:** `True` where it was applied (glibc), `False` elsewhere (nothing changes: other C libraries and
    operating systems have their own policies).

    !!! Example
        ```python
        import ccjax
        ccjax.reuse_freed_memory()   # first: before any JAX array, then build and apply as usual
        ```
    """
    if isinstance(keep_bytes, bool) or not isinstance(keep_bytes, int) or not 0 <= keep_bytes < 2**31:
        raise ValueError(f"keep_bytes must be an int in [0, 2**31), got {keep_bytes!r}")
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    return all(
        bool(libc.mallopt(option, value))
        for option, value in ((_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, int(keep_bytes)), (_M_ARENA_MAX, 1))
    )
