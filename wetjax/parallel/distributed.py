"""Several processes, one SPMD program: ``jax.distributed`` across hosts or GPUs.

Every process runs the same script. :func:`initialize` connects it to the others (before any
JAX computation); after that ``jax.devices()`` lists every process's devices, so
``wj.sharding.shard_batch(state)`` splits a batch over all of them and ``wj.run`` advances it as
one program: each process integrates the replicas on its own devices, the shared neighbour-list
rebuild decision is an all-reduce, and the host-side checks after each chunk (instability,
overflow, energy books, flow speed) see the whole batch, gathered from all processes
(:func:`wetjax.sim.sharding.to_host`). Per-replica arithmetic does not depend on the split, so
the result is bit-identical to the same batch in one process (tested with two local processes,
one CPU device each). Every process must build the same batch (same seeds, same parameters) and
call the same wetjax functions in the same order.

Launch, one process per host (or per GPU), with the coordinator's address known to all::

    # on every host k = 0 .. P-1 (or let SLURM / Open MPI / Kubernetes provide them: with no
    # arguments and no variables, jax.distributed detects those cluster environments itself)
    WETJAX_COORDINATOR=host0:29500 WETJAX_NUM_PROCESSES=P WETJAX_PROCESS_ID=k python sweep.py

and in ``sweep.py``, first thing: ``wetjax.parallel.distributed.initialize()``. On one machine
:func:`launch_local` starts P such processes on the loopback address (what the test does).

On CPUs the processes exchange data through gloo (``jax_cpu_collectives_implementation``), which
:func:`initialize` selects; on GPUs through NCCL, which JAX uses by default.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Sequence

from ..errors import InvalidInputError

COORDINATOR = "WETJAX_COORDINATOR"
NUM_PROCESSES = "WETJAX_NUM_PROCESSES"
PROCESS_ID = "WETJAX_PROCESS_ID"


def _int_from(value, name: str) -> int | None:
    if value is None or value == "":
        return None
    try:
        return int(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be an integer, got {value!r}") from None


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, *, timeout_s: int = 300) -> None:
    """Join this process to a multi-process JAX program.

    coordinator: ``host:port`` of process 0 (default: ``$WETJAX_COORDINATOR``); num_processes
    and process_id likewise (``$WETJAX_NUM_PROCESSES``, ``$WETJAX_PROCESS_ID``). With none of
    them given or set, ``jax.distributed.initialize()`` detects a cluster environment (SLURM,
    Open MPI, Kubernetes) itself. Must run before any JAX computation in this process (before
    the first ``wj.run``, ``initial_states`` or JAX array); ``import wetjax`` alone is fine."""
    import jax

    coordinator = coordinator or os.environ.get(COORDINATOR) or None
    num_processes = num_processes if num_processes is not None else _int_from(
        os.environ.get(NUM_PROCESSES), NUM_PROCESSES)
    process_id = process_id if process_id is not None else _int_from(
        os.environ.get(PROCESS_ID), PROCESS_ID)
    given = [v is not None for v in (coordinator, num_processes, process_id)]
    if any(given) and not all(given):
        raise InvalidInputError("give the coordinator address, the number of processes and this "
                                "process's id together (or none of them, on a cluster that JAX "
                                "detects)")
    if all(given):
        if ":" not in coordinator:
            raise InvalidInputError(f"coordinator must be host:port, got {coordinator!r}")
        if num_processes < 1 or not 0 <= process_id < num_processes:
            raise InvalidInputError(f"process_id must be in [0, {num_processes}) and "
                                    f"num_processes >= 1; got {process_id}, {num_processes}")
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        raise InvalidInputError(
            "JAX has already computed something in this process: call "
            "wetjax.parallel.distributed.initialize() first thing, before any wetjax run or JAX "
            "array")
    # CPU devices of different processes talk through gloo (no effect on GPUs, which use NCCL)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes, process_id,
                               initialization_timeout=timeout_s)


def is_coordinator() -> bool:
    """True in process 0 (the one that should write files and print)."""
    import jax

    return jax.process_index() == 0


def free_port() -> int:
    """A TCP port free on the loopback interface now (for a local coordinator)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def launch_local(argv: Sequence[str], processes: int = 2, *, timeout_s: float | None = None,
                 env: dict | None = None) -> list[subprocess.CompletedProcess]:
    """Run ``python argv...`` as ``processes`` processes on this machine, joined through a
    coordinator on the loopback address (each process calls :func:`initialize` with no
    arguments). Each process is confined to one core when there are enough (``WETJAX_CORES``).
    Returns the finished processes (stdout and stderr captured), in process order."""
    if processes < 1:
        raise InvalidInputError(f"processes must be >= 1, got {processes}")
    from .cores import ENVIRONMENT, available_cores

    cores = available_cores()
    base = dict(os.environ if env is None else env)
    base[COORDINATOR] = f"127.0.0.1:{free_port()}"
    base[NUM_PROCESSES] = str(processes)
    procs = []
    for k in range(processes):
        child = dict(base, **{PROCESS_ID: str(k)})
        if len(cores) >= processes:
            child[ENVIRONMENT] = str(cores[k])
        procs.append(subprocess.Popen([sys.executable, *argv], env=child, text=True,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    done = []
    try:
        for proc in procs:
            out, err = proc.communicate(timeout=timeout_s)
            done.append(subprocess.CompletedProcess(proc.args, proc.returncode, out, err))
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
    return done
