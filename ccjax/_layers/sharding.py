"""Batches over devices with `jax.sharding`: many cages, or one fit's many points, split along a batch axis.

`batch_mesh()` is a one-axis `jax.sharding.Mesh` over the devices (`jax.devices()`: every GPU, or every
device of every process after `jax.distributed.initialize()`); `shard_batch` places arrays with a
`NamedSharding` that splits their leading axis over it, so that `jit` runs each device's share where it
lies; `batch_map(fn, in_axes)` runs `fn` per device with `shard_map` (each device sees its share of the
batched arguments and all of the replicated ones, such as a `Subdivide` layer), padding the batch to a
multiple of the device count. The stencil and patch kernels need no communication across the batch, so
sharded results equal the single-device ones.
"""

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .._errors import InputError

__all__ = ["BATCH_AXIS", "batch_map", "batch_mesh", "shard_batch"]

BATCH_AXIS = "batch"


def batch_mesh(devices: Sequence[jax.Device] | None = None) -> jax.sharding.Mesh:
    """A one-axis device mesh (axis name `"batch"`) over `devices` (default: `jax.devices()`).

    **Arguments:** `devices`, the devices to split batches over.

    **Returns:** a `jax.sharding.Mesh` of shape `(len(devices),)`.
    """
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise InputError("batch_mesh needs at least one device")
    return jax.sharding.Mesh(np.asarray(devices), (BATCH_AXIS,))


def shard_batch(tree, mesh: jax.sharding.Mesh | None = None):
    """Places every array of `tree` on `mesh`'s devices, split along its leading axis.

    **Arguments:** `tree`, a pytree of arrays whose leading axes (the batch) are divisible by the number of
    devices; `mesh`, a `batch_mesh()` (the default).

    **Returns:** the same pytree of `jax.Array`s with `NamedSharding(mesh, PartitionSpec("batch"))`: `jit`-ed
    functions of them (a `Subdivide` layer, a loss) run data-parallel, each device on its share.
    """
    mesh = batch_mesh() if mesh is None else mesh
    n = mesh.devices.size
    sharding = NamedSharding(mesh, PartitionSpec(BATCH_AXIS))

    def place(a):
        a = jnp.asarray(a)
        if a.ndim == 0 or a.shape[0] % n:
            raise InputError(f"shard_batch: a leading axis of {a.shape[:1]} does not split over {n} devices")
        return jax.device_put(a, sharding)

    return jax.tree.map(place, tree)


def batch_map(fn: Callable, in_axes=0, *, mesh: jax.sharding.Mesh | None = None) -> Callable:
    """`fn` mapped over a batch split across devices (`shard_map`), like a data-parallel `vmap`.

    **Arguments:**

    - `fn`: a function of whole batches: called on each device with its share of the batched arguments
      (leading axis `B / n_devices`) and with the replicated arguments whole; its outputs must keep the batch
      as their leading axis (any JAX function of batched inputs does, e.g. a `Subdivide` layer).
    - `in_axes`: per positional argument, `0` (split along the leading axis) or `None` (replicated, e.g. a
      layer or its parameters); one value for all arguments, or a tuple.
    - `mesh`: a `batch_mesh()` (the default: all devices).

    **Returns:** a function of the same arguments. The batch is padded to a multiple of the device count
    (repeating its last entry) and the padding dropped from the outputs, so any batch size works. It is
    `jit`-compiled (`equinox.filter_jit`: non-array arguments are static) and differentiable.

    !!! Example
        ```python
        sub = ccjax.Subdivide(mesh, levels=3)
        refine_all = ccjax.batch_map(lambda layer, x: layer(x), in_axes=(None, 0))
        fine = refine_all(sub, cages)   # cages (B, n_vertices, 3), split over jax.devices()
        ```
    """
    mesh = batch_mesh() if mesh is None else mesh
    n_devices = mesh.devices.size

    @eqx.filter_jit
    def mapped(*args):
        axes = (in_axes,) * len(args) if not isinstance(in_axes, (tuple, list)) else tuple(in_axes)
        if len(axes) != len(args):
            raise InputError(f"batch_map: in_axes has {len(axes)} entries for {len(args)} arguments")
        if any(a not in (0, None) for a in axes):
            raise InputError(f"batch_map: in_axes entries must be 0 or None, got {axes}")
        dynamic, static = eqx.partition(args, eqx.is_array)
        sizes = {leaf.shape[0] for arg, a in zip(dynamic, axes) if a == 0 for leaf in jax.tree.leaves(arg)}
        if len(sizes) != 1:
            raise InputError(f"batch_map: batched arguments need one common leading size, got {sorted(sizes)}")
        size = sizes.pop()
        padded = -size % n_devices
        if padded:
            pad = lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], padded, axis=0)])  # noqa: E731
            dynamic = tuple(jax.tree.map(pad, arg) if a == 0 else arg for arg, a in zip(dynamic, axes))
        specs = tuple(PartitionSpec(BATCH_AXIS) if a == 0 else PartitionSpec() for a in axes)

        def local(*shares):
            return fn(*eqx.combine(shares, static))

        # check_vma=False: the ccjax primitives carry no varying-manual-axes types; replicated inputs'
        # cotangents are then summed over the devices by shard_map's transpose.
        out = jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(BATCH_AXIS),
                            check_vma=False)(*dynamic)
        return jax.tree.map(lambda o: o[:size], out) if padded else out

    return mapped
