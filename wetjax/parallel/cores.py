"""Work placement on CPU cores: one XLA execution stream per core (ensembles run one worker
process per core, :mod:`wetjax.parallel.replicas`).

Why: XLA's CPU runtime splits each small fusion of a step over its thread pool. For the step's
few-microsecond kernels the hand-offs between cores cost more than they save: on the 2-core
development machine a 506-disk dry step is faster confined to one core than with default
threading (benchmarks/compare.py, rows wetjax_dry and wetjax_dry_all_threads; docs/performance.md).
So a single system should run on one core, and an ensemble uses the other cores by running
replicas in other processes, each confined to its own core (``run_replicas``), rather than
by vmapping them into one program that all cores share (``jax.vmap`` batching is no faster per
disk on the CPU than one replica at a time; docs/performance.md).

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
    confined to one core afterwards (docs/design.md, "Work placement"). ``import wetjax`` calls
    it first thing (jax-md starts the runtime when it is imported); without the variable it does
    nothing."""
    choice = os.environ.get(ENVIRONMENT, "").strip()
    if choice and choice != "all":
        use_cores(parse(choice))


def parse(choice: str) -> list[int]:
    """``one`` (a free core: :func:`free_core`) or a comma-separated list of core numbers."""
    if choice == "one":
        return [free_core()]
    try:
        return [int(c) for c in choice.split(",")]
    except ValueError:
        raise InvalidInputError(
            f"cores must be 'one', 'all' or a list like 0,1; got {choice!r}") from None


_HELD: dict[int, int] = {}  # core -> the open lock file's descriptor, held while we live
CHOSEN: dict = {}
"""How :func:`free_core` chose (``core``, ``how``), for the run's log."""


def lock_folder() -> str:
    """Where the per-core lock files live: ``WETJAX_CORE_LOCKS``, else one folder per user in
    the temporary folder, shared by all their jobs."""
    import tempfile

    return os.environ.get("WETJAX_CORE_LOCKS") or os.path.join(
        tempfile.gettempdir(), f"wetjax-cores-{os.getuid()}")


def free_core() -> int:
    """A core no other wetjax process holds: each process that chooses takes an exclusive
    ``flock`` on one lock file per core and keeps it until it exits (the kernel drops it even
    on SIGKILL), so two jobs started together land on different cores. When every available
    core is held, the least busy one (by /proc/stat over 0.1 s). Recorded in :data:`CHOSEN`."""
    import fcntl

    cores = available_cores()
    if _HELD:
        core = next(iter(_HELD))
        if core in cores:
            return core
    folder = lock_folder()
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        folder = None
    # the least busy first: a core a non-wetjax job keeps busy is taken last
    for core in (sorted(cores, key=_busy_order(cores).index) if folder else ()):
        try:
            fd = os.open(os.path.join(folder, f"core-{core}.lock"), os.O_RDWR | os.O_CREAT,
                         0o666)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _HELD[core] = fd
        CHOSEN.update(core=core, how="free: no other wetjax process holds it")
        return core
    core = _busy_order(cores)[0]
    CHOSEN.update(core=core, how="every core is held by a wetjax process: the least busy one")
    return core


def _busy_order(cores: list[int]) -> list[int]:
    """``cores`` from the least to the most busy over 0.1 s (/proc/stat), ties by number."""
    import time

    def busy():
        out = {}
        try:
            with open("/proc/stat") as f:
                for line in f:
                    name, *values = line.split()
                    if name.startswith("cpu") and name[3:].isdigit():
                        v = [int(x) for x in values]
                        out[int(name[3:])] = sum(v) - v[3] - (v[4] if len(v) > 4 else 0)
        except OSError:
            pass
        return out

    before = busy()
    time.sleep(0.1)
    after = busy()
    return sorted(cores, key=lambda c: (after.get(c, 0) - before.get(c, 0), c))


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
