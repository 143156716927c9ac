"""Spread the instance axis over all local devices with JAX's own machinery (Mesh +
NamedSharding): a batch of B instances runs B / n on each of n devices, and the jitted segment is
partitioned by XLA with no change to envs, executors or harness code. Decision-boundary data comes
back once per boundary, as before.

Multi-host: each process (``jax.distributed.initialize``) takes its share of the items and shards
it over its own local devices; see adahvla_jax.evaluate --num-processes.
"""

from __future__ import annotations

import warnings

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P


def local_mesh(batch: int) -> Mesh | None:
    """A 1-D mesh over the local devices, or None for one device or an indivisible batch."""
    devices = jax.local_devices()
    if len(devices) < 2:
        return None
    if batch % len(devices):
        warnings.warn(f"batch {batch} does not divide over {len(devices)} devices; running on one. "
                      f"Use a multiple of {len(devices)} to shard.", stacklevel=2)
        return None
    return Mesh(np.array(devices), ("batch",))


def shard(tree, mesh: Mesh | None, batch: int, axes=None):
    """Place a pytree: leaves with a leading batch axis split over the mesh, the rest replicated.
    ``axes`` (a matching pytree of 0/None, as for vmap) overrides the shape-based guess."""
    if mesh is None:
        return tree
    split, full = NamedSharding(mesh, P("batch")), NamedSharding(mesh, P())

    def put(x, ax=None):
        if not hasattr(x, "shape"):
            return x
        batched = ax == 0 if axes is not None else (x.ndim >= 1 and x.shape[0] == batch)
        return jax.device_put(x, split if batched else full)
    if axes is None:
        return jax.tree_util.tree_map(put, tree)
    return jax.tree_util.tree_map(put, tree, axes, is_leaf=lambda v: v is None)


def initialize_distributed(coordinator: str | None, num_processes: int | None, process_id: int | None) -> tuple[int, int]:
    """jax.distributed.initialize from CLI values (or JAX's usual environment variables when all are
    None); returns (process index, process count)."""
    if coordinator or num_processes:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id)
    return jax.process_index(), jax.process_count()
