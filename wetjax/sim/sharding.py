"""Batched runs over several devices (``jax.sharding``).

A batched state (from ``initial_states``) is split along its replica axis over a 1-D device mesh;
the compiled, vmapped chunk then runs as one SPMD program, each device advancing its share of the
replicas, and the shared rebuild decision becomes an all-reduce. Per-replica arithmetic does not
depend on the split, so results are bit-identical to one device.

On a CPU host, XLA exposes one device unless told otherwise: start Python with
``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (before jax is imported) to get one device
per core. On a GPU node every GPU is a device. Across processes (hosts, or one process per GPU)
start every process with :func:`wetjax.parallel.distributed.initialize` first; the default mesh
then spans all processes' devices and every process runs the same script on the same batch (one
SPMD program: each process advances the replicas on its own devices, and the host-side checks
of :func:`wetjax.run` see the whole batch through :func:`to_host`).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..errors import InvalidInputError

BATCH_MESH_AXIS = "replicas"


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all of them)."""
    devices = list(jax.devices() if devices is None else devices)
    return Mesh(np.asarray(devices), (BATCH_MESH_AXIS,))


def shard_batch(state, mesh: Mesh | None = None):
    """Place a batched state (leading replica axis on every leaf) across ``mesh``; the number of
    replicas must be a multiple of the number of devices."""
    mesh = batch_mesh() if mesh is None else mesh
    if not state.batched:
        raise InvalidInputError("shard_batch needs a batched state (initial_states)")
    replicas = state.derivatives.shape[0]
    n_dev = mesh.devices.size
    if replicas % n_dev:
        raise InvalidInputError(
            f"{replicas} replicas cannot be split evenly over {n_dev} devices; use a multiple "
            f"of {n_dev}")
    split = NamedSharding(mesh, PartitionSpec(BATCH_MESH_AXIS))
    whole = NamedSharding(mesh, PartitionSpec())

    def place(x):
        if hasattr(x, "shape") and x.ndim >= 1 and x.shape[0] == replicas:
            return jax.device_put(x, split)
        return jax.device_put(x, whole) if hasattr(x, "shape") else x

    return jax.tree_util.tree_map(place, state)


def to_host(x, dtype=None) -> np.ndarray:
    """The whole value of an array as a host numpy array. For an array split over the devices
    of several processes this gathers the other processes' shards, a collective: every process
    must call it at the same point of the same script (the SPMD discipline)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated:
        from jax.experimental import multihost_utils

        x = multihost_utils.process_allgather(x, tiled=True)
    return np.asarray(x, dtype)


def tree_to_host(tree):
    """:func:`to_host` on every array leaf of a pytree (records, a state)."""
    return jax.tree_util.tree_map(lambda x: to_host(x) if hasattr(x, "shape") else x, tree)


def mesh_of(state) -> Mesh | None:
    """The mesh a state is split over (None for a state on one device)."""
    sharding = getattr(state.derivatives, "sharding", None)
    if isinstance(sharding, NamedSharding) and sharding.mesh.devices.size > 1:
        return sharding.mesh
    return None
