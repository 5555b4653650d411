"""Seeds across devices: a program batched over seeds, placed on a one-axis device mesh.

Every seed of a run is independent, so the seed axis splits across devices with no
communication: `over_seeds` wraps a seed-batched function in `jax.shard_map`, each device
running its share of the seeds. The seed count must be a multiple of the mesh's size;
`pad_seeds` repeats the last seed to get there (its copies compute what it computes, and
are dropped), so the results are those of the unpadded run.

The same code runs on one device, on N host devices of a CPU, on GPUs, and across
processes (`jax.distributed`: the mesh then holds every process's devices, and
`to_host` gathers a result onto each process).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

SEED_AXIS = "seeds"


def seed_mesh(devices=None) -> Mesh:
    """A mesh with one axis, `SEED_AXIS`, over `devices` (default: every process's devices)."""
    return Mesh(np.array(jax.devices() if devices is None else list(devices)), (SEED_AXIS,))


def padded_count(n: int, mesh: Mesh) -> int:
    """The least multiple of the mesh's size that holds `n` seeds."""
    return math.ceil(n / mesh.size) * mesh.size


def pad_seeds(tree, n: int):
    """Each leaf's axis 0 extended to `n` by repeating its last entry."""
    def pad(x):
        extra = n - x.shape[0]
        if extra < 0:
            raise ValueError(f"cannot pad {x.shape[0]} seeds down to {n}")
        return x if extra == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], extra, 0)])
    return jax.tree.map(pad, tree)


def seed_sharding(mesh: Mesh) -> NamedSharding:
    """Axis 0 split over the mesh (a leaf's seeds), the rest whole."""
    return NamedSharding(mesh, PartitionSpec(SEED_AXIS))


def put_seeds(tree, mesh: Mesh):
    """Host or device values with a seed axis 0 placed on the mesh, each device its share
    (on several processes, every process passes the whole value)."""
    sharding = seed_sharding(mesh)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])
    return jax.tree.map(put, tree)


def put_shared(tree, mesh: Mesh):
    """Values every seed reads, replicated on every device of the mesh."""
    sharding = NamedSharding(mesh, PartitionSpec())

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])
    return jax.tree.map(put, tree)


def over_seeds(fn, mesh: Mesh, in_axes=0):
    """`fn` (seed-batched: axis 0 of each argument with `in_axes` 0 and of every output is
    the seed) run on the mesh, each device on its share of the seeds. `in_axes`: 0 or None
    per positional argument (None: the same value for every seed, e.g. a round index).
    The seed count must be a multiple of `mesh.size` (`pad_seeds`)."""
    def spec(axis):
        return PartitionSpec(SEED_AXIS) if axis == 0 else PartitionSpec()

    def run(*args):
        axes = (in_axes,) * len(args) if not isinstance(in_axes, (tuple, list)) else tuple(in_axes)
        if len(axes) != len(args):
            raise ValueError(f"in_axes has {len(axes)} entries for {len(args)} arguments")
        for a, x in zip(axes, args):
            for leaf in jax.tree.leaves(x) if a == 0 else ():
                if leaf.shape[0] % mesh.size:
                    raise ValueError(f"{leaf.shape[0]} seeds do not split over {mesh.size} devices; "
                                     f"pad them to {padded_count(leaf.shape[0], mesh)} with pad_seeds")
        # check_vma off: the per-seed programs' lax.cond branches mix seed-varying and
        # constant values, which the check would ask to annotate one by one.
        return jax.shard_map(fn, mesh=mesh, in_specs=tuple(spec(a) for a in axes),
                             out_specs=PartitionSpec(SEED_AXIS), check_vma=False)(*args)
    return run


def to_host(tree):
    """A tree of (possibly sharded, possibly multi-process) arrays as numpy arrays, whole on
    every process."""
    if jax.process_count() == 1:
        return jax.tree.map(np.asarray, tree)
    from jax.experimental import multihost_utils
    return multihost_utils.process_allgather(tree, tiled=True)
