"""Work placement on CPU cores: one XLA execution stream per core, and ensembles as one worker
process per core.

Why: XLA's CPU runtime splits each small fusion of a step over its thread pool. For the step's
few-microsecond kernels the hand-offs between cores cost more than they save: on the 2-core
development machine a 506-disk dry step takes 53 ns per disk-step confined to one core against
66 with default threading (benchmarks/compare.py, rows wetjax_dry and wetjax_dry_all_threads;
one-off A/B runs while developing this gave 1.6-2x at N = 506 and 1.3x at N = 50600).
So a single system should run on one core, and an ensemble uses the other cores by running
replicas in other processes, each confined to its own core (:func:`run_replicas`), rather than
by vmapping them into one program that all cores share (``jax.vmap`` batching measured no
faster per disk on the CPU than one replica at a time).

On a GPU none of this applies: use :mod:`wetjax.sharding` (every GPU a device).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterable, Sequence

import numpy as np

from .errors import InvalidInputError

ENVIRONMENT = "WETJAX_CORES"


def apply_environment() -> None:
    """Honour ``WETJAX_CORES`` (``one``, ``all`` or a list like ``0`` / ``0,1``). Called by
    ``import wetjax`` before jax starts its CPU runtime: XLA sizes its thread pool from the cores
    the process may use at that moment, and one thread on one core measured faster than two
    threads confined to one core afterwards (float32 dry step: 55 vs 100 ns per disk-step, a
    one-off A/B run)."""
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


def _take(params, i: int, batch: int):
    return type(params)(*(np.asarray(v)[i] if np.ndim(v) == 1 and np.size(v) == batch else v
                          for v in params))


def _worker(task):
    """One process (already confined to its core by WETJAX_CORES at ``import wetjax``): run its
    replicas one after the other, chunk by chunk, checkpointing each replica after every chunk
    when a folder is given (and resuming from a checkpoint found there)."""
    _core, scene, jobs, steps, state_kw, run_kw, folder = task
    from . import checkpoint, runner

    out = []
    for index, particles, params in jobs:
        path = None if folder is None else _replica_path(folder, index)
        identity = _check_identity(path, index, params)
        records: list[dict] = []
        if path is not None and os.path.exists(path):
            state = checkpoint.load(path, scene)
            kept = checkpoint.load_extra(path)
            if kept:
                records.append(kept)
        else:
            state = runner.initial_state(scene, particles, params, **state_kw)
        every, chunk = run_kw["record_every"], run_kw["chunk_steps"]
        if every:  # whole record intervals per chunk, as wetjax.run makes them
            chunk = max(every, (chunk // every) * every)
        while int(state.step) < steps:
            n = min(chunk, steps - int(state.step))
            res = runner.run(scene, state, params, n, record_every=every, chunk_steps=chunk)
            state = res.state
            records.append({k: np.asarray(v) for k, v in res.records.items()})
            if path is not None:
                checkpoint.save(path, state, identity, extra=_joined(records))
        out.append((index, checkpoint.pack(state), _joined(records)))
    return out


def _replica_path(folder: str, index: int) -> str:
    return os.path.join(folder, f"replica-{index}.npz")


def _check_identity(path: str | None, index: int, params) -> dict:
    """The metadata a replica's checkpoint carries (its index and parameters); raises if the
    checkpoint at ``path`` was written for another replica or other parameters."""
    from . import checkpoint

    identity = {"replica": index,
                "params": {k: float(np.asarray(v)) for k, v in params._asdict().items()}}
    if path is not None and os.path.exists(path):
        found = checkpoint.metadata(path)
        if found != identity:
            raise InvalidInputError(
                f"{path} was written for another replica or other parameters "
                f"({found} against {identity}); use another checkpoint folder")
    return identity


def _joined(records: list[dict]) -> dict:
    if not records:
        return {}
    return {k: np.concatenate([r[k] for r in records]) for k in records[0]}


def _serve(task, send) -> None:
    try:
        send.send((True, _worker(task)))
    except BaseException as err:  # noqa: BLE001 -- reported to the parent, which raises
        import traceback

        send.send((False, f"{type(err).__name__}: {err}\n{traceback.format_exc()}"))
    finally:
        send.close()


def run_replicas(
    scene,
    particles,
    params,
    steps: int,
    *,
    processes: int | None = None,
    cores: Sequence[int] | None = None,
    record_every: int | None = None,
    chunk_steps: int = 10_000,
    skin: float | None = None,
    check_dt: bool = True,
    checkpoint_dir: str | None = None,
) -> list:
    """Run independent replicas, spread over worker processes, one per core.

    particles: one ``Particles`` for all replicas, or a sequence (one per replica).
    params: a ``Params`` whose leaves may be 1-D arrays with one value per replica (as for
    ``initial_states``). Returns one :class:`wetjax.runner.RunResult` per replica, in order.

    Every replica is run as a single system, with its own neighbour-rebuild decisions, by the
    same compiled program on one core, so its result does not depend on how many processes
    share the work (bit-identical for any ``processes``; tested). Replicas are dealt to the
    processes in turn; each process pays its own start-up and compilation (a few seconds), so
    this pays off for runs of more than a few seconds per replica.

    checkpoint_dir: a folder where every replica's state and records are checkpointed after each
    chunk (``replica-<i>.npz``). Calling again with the same folder resumes each replica where
    it stopped (an interrupted ensemble loses at most a chunk per replica) and continues to
    ``steps``: the result equals an uninterrupted run bit for bit (tested). A checkpoint written
    for another replica or other parameters is refused.
    """
    from . import checkpoint
    from .parameters import Params
    from .particles import Particles
    from .runner import DEFAULT_SKIN, RunResult, _validate

    seq = [particles] if isinstance(particles, Particles) else list(particles)
    if not isinstance(params, Params):
        raise InvalidInputError("params must be a wetjax.Params")
    sizes = {len(seq)} if len(seq) > 1 else set()
    if params.batch_size() is not None:
        sizes.add(params.batch_size())
    if len(sizes) > 1:
        raise InvalidInputError(f"inconsistent numbers of replicas: {sorted(sizes)}")
    batch = sizes.pop() if sizes else 1
    if len(seq) == 1:
        seq = seq * batch
    skin = DEFAULT_SKIN if skin is None else skin
    jobs = [(i, seq[i], _take(params, i, batch)) for i in range(batch)]
    for _, configuration, p in jobs:  # every replica's input, before any process starts
        _validate(scene, [configuration], p, skin, check_dt)
    cores = list(available_cores() if cores is None else cores)
    if not set(cores) <= set(available_cores()) or not cores:
        raise InvalidInputError(f"cores {cores} are not among the available cores "
                                f"{available_cores()}")
    processes = min(len(cores) if processes is None else int(processes), batch)
    if processes < 1:
        raise InvalidInputError(f"processes must be >= 1, got {processes}")
    state_kw = {"skin": skin, "check_dt": check_dt}
    run_kw = {"record_every": record_every, "chunk_steps": chunk_steps}
    if checkpoint_dir is not None:
        checkpoint_dir = os.path.abspath(os.fspath(checkpoint_dir))
        os.makedirs(checkpoint_dir, exist_ok=True)
        for index, _, p in jobs:  # refuse a foreign checkpoint before any process starts
            _check_identity(_replica_path(checkpoint_dir, index), index, p)
    tasks = [(cores[k % len(cores)], scene, jobs[k::processes], steps, state_kw, run_kw,
              checkpoint_dir) for k in range(processes)]
    # spawn, not fork: a forked child would inherit this process's already-started XLA runtime.
    # Each child gets WETJAX_CORES so that it is confined before its jax starts.
    ctx = multiprocessing.get_context("spawn")
    workers = []
    saved = os.environ.get(ENVIRONMENT)
    try:
        for task in tasks:
            receive, send = ctx.Pipe(duplex=False)
            os.environ[ENVIRONMENT] = str(task[0])
            proc = ctx.Process(target=_serve, args=(task, send), daemon=True)
            proc.start()
            send.close()
            workers.append((proc, receive))
    finally:
        if saved is None:
            os.environ.pop(ENVIRONMENT, None)
        else:
            os.environ[ENVIRONMENT] = saved
    parts = []
    for proc, receive in workers:
        try:
            ok, payload = receive.recv()
        except EOFError:
            ok, payload = False, "the worker process died"
        proc.join()
        if not ok:
            raise RuntimeError(f"a run_replicas worker failed: {payload}")
        parts.append(payload)
    results = [None] * batch
    for part in parts:
        for index, packed, records in part:
            results[index] = RunResult(checkpoint.unpack(packed, scene), records)
    return results
