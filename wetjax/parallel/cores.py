"""Work placement on CPU cores: one XLA execution stream per core (ensembles run one worker
process per core, :mod:`wetjax.parallel.replicas`).

Why: XLA's CPU runtime splits each small fusion of a step over its thread pool. For the step's
few-microsecond kernels the hand-offs between cores cost more than they save: on the 2-core
development machine a 506-disk dry step is faster confined to one core than with default
threading (benchmarks/compare.py, rows wetjax_dry and wetjax_dry_all_threads; docs/design.md).
So a single system should run on one core, and an ensemble uses the other cores by running
replicas in other processes, each confined to its own core (``run_replicas``), rather than
by vmapping them into one program that all cores share (``jax.vmap`` batching is no faster per
disk on the CPU than one replica at a time; docs/design.md).

On a GPU none of this applies: use :mod:`wetjax.sim.sharding` (every GPU a device).
"""

from __future__ import annotations

import os
from collections.abc import Iterable

from ..errors import InvalidInputError

ENVIRONMENT = "WETJAX_CORES"


def apply_environment() -> None:
    """Honour ``WETJAX_CORES`` (``one``, ``all`` or a list like ``0`` / ``0,1``). Call it before
    jax starts its CPU runtime (the first JAX array): XLA sizes its thread pool from the cores
    the process may use at that moment, and one thread on one core is faster than two threads
    confined to one core afterwards (docs/design.md). ``import wetjax`` calls it first thing
    (jax-md starts the runtime when it is imported); without the variable it does nothing."""
    choice = os.environ.get(ENVIRONMENT, "").strip()
    if choice and choice != "all":
        use_cores(parse(choice))


def parse(choice: str) -> list[int]:
    """``one`` (the first available core) or a comma-separated list of core numbers."""
    if choice == "one":
        return available_cores()[:1]
    try:
        return [int(c) for c in choice.split(",")]
    except ValueError:
        raise InvalidInputError(
            f"cores must be 'one', 'all' or a list like 0,1; got {choice!r}") from None


def available_cores() -> list[int]:
    """The CPU cores this process may run on."""
    return sorted(os.sched_getaffinity(0))


def use_cores(cores: Iterable[int]) -> None:
    """Confine this process -- every thread it has now, XLA's thread pool included, and every
    thread it starts later -- to ``cores`` (e.g. ``{0}``).

    Works at any time, but XLA keeps the thread pool it sized at start-up: for the full effect
    set ``WETJAX_CORES`` (e.g. ``WETJAX_CORES=0``) before ``import wetjax``, or start Python
    under ``taskset -c 0``."""
    cores = {int(c) for c in cores}
    allowed = set(available_cores())
    if not cores or not cores <= allowed:
        raise InvalidInputError(f"cores {sorted(cores)} are not a non-empty subset of the "
                                f"available cores {sorted(allowed)}")
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cores)
        except OSError:  # a thread that ended meanwhile
            pass
    os.sched_setaffinity(0, cores)
