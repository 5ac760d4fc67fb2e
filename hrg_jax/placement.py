"""Where arrays live: a 1-D device mesh over which batches are sharded ('data') and the state
replicated, so the same code runs on one CPU or many devices and processes."""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


@dataclass
class Placement:
    """A 1-D device mesh: batches sharded over 'data', state replicated."""

    mesh: Mesh

    @classmethod
    def create(cls, num_devices: int = 0) -> "Placement":
        """Mesh over the first `num_devices` devices (0: all; every process's after
        `jax.distributed.initialize`, ordered by process so each holds a contiguous block)."""
        devices = sorted(jax.devices(), key=lambda d: (d.process_index, d.id))
        if num_devices:
            if num_devices > len(devices):
                raise ValueError(f"--num-devices {num_devices}: only {len(devices)} devices")
            if jax.process_count() > 1 and num_devices != len(devices):
                raise ValueError(f"--num-devices {num_devices}: with {jax.process_count()} processes the mesh "
                                 f"spans all {len(devices)} devices; use --num-devices 0")
            devices = devices[:num_devices]
        return cls(Mesh(np.asarray(devices), ("data",)))

    @property
    def size(self) -> int:
        """Number of devices."""
        return self.mesh.size

    @property
    def replicated(self) -> NamedSharding:
        """Sharding of the state."""
        return NamedSharding(self.mesh, PartitionSpec())

    @property
    def batch(self) -> NamedSharding:
        """Sharding of batch arrays (leading axis over 'data')."""
        return NamedSharding(self.mesh, PartitionSpec("data"))

    def put_batch(self, batch: Mapping[str, np.ndarray], keys: Iterable[str]) -> dict[str, jax.Array]:
        """Global host batch -> sharded device arrays; each process places only the rows its
        own devices hold (every process holds the same seeded global batch)."""
        return {k: _put_global(np.asarray(batch[k]), self.batch) for k in keys}


def _put_global(a: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """A global array from a host array that every process holds whole: local shards only."""
    return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])


def any_process(flag: bool) -> bool:
    """True on every process when `flag` is true on any (stop decisions must not diverge)."""
    if jax.process_count() == 1:
        return flag
    from jax.experimental import multihost_utils

    return bool(np.max(multihost_utils.process_allgather(np.int32(flag))))


def pad(a: np.ndarray, size: int) -> np.ndarray:
    """Pad the leading axis to `size` with zeros (fixed shapes: no recompiles)."""
    if len(a) == size:
        return a
    padding = np.zeros((size - len(a),) + a.shape[1:], a.dtype)
    return np.concatenate([a, padding])
