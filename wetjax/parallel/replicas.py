"""Ensembles of independent replicas as one worker process per core (see
:mod:`wetjax.parallel.cores` for why processes, not one vmapped program, on the CPU).

Every replica runs as a single system through :func:`wetjax.run` on one core, checkpointed after
every chunk when a folder is given, so its result does not depend on how many processes share
the work, and an interrupted ensemble resumes bit-identically.
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
from collections.abc import Sequence

import jax
import numpy as np

from ..errors import InvalidInputError
from ..io import checkpoint
from ..model.parameters import Params
from ..model.particles import Particles
from ..sim import runner
from ..sim.recording import Record, concat
from ..sim.runner import DEFAULT_SKIN, RunResult
from .cores import ENVIRONMENT, available_cores


def _take(params, i: int, batch: int):
    """Replica i's parameters (scalars) from a batched ``Params``."""
    return type(params)(*(np.asarray(v)[i] if np.ndim(v) == 1 and np.size(v) == batch else v
                          for v in params))


def _run_replica(scene, job, steps, state_kw, run_kw, folder):
    """One replica as a single system on this core, checkpointed after every chunk when a
    folder is given and resumed from a checkpoint found there. Returns (index, packed final
    state, records, the step this attempt started from)."""
    index, particles, params = job
    record = run_kw["record"]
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
    start = int(state.step)

    def keep(state, recs):
        records.append({k: np.asarray(v) for k, v in recs.items()})
        if path is not None:
            checkpoint.save(path, state, identity, extra=concat(records, False))

    res = runner.run(scene, state, params, steps - start, record,
                     chunk_steps=run_kw["chunk_steps"], on_chunk=keep)
    return index, checkpoint.pack(res.state), concat(records, False), start


def _worker(task):
    """One process (confined to its core by ``WETJAX_CORES``): run its replicas one after the
    other."""
    _core, scene, jobs, steps, state_kw, run_kw, folder, x64 = task
    jax.config.update("jax_enable_x64", x64)  # as in the parent (spawned: a fresh JAX)
    return [_run_replica(scene, job, steps, state_kw, run_kw, folder) for job in jobs]


def _cluster_task(scene, job, steps, state_kw, run_kw, folder, x64):
    """One replica as one task of a cluster engine (a worker process of its own)."""
    jax.config.update("jax_enable_x64", x64)
    return _run_replica(scene, job, steps, state_kw, run_kw, folder)


def _replica_path(folder: str, index: int) -> str:
    return os.path.join(folder, f"replica-{index}.npz")


def _check_identity(path: str | None, index: int, params) -> dict:
    """The metadata a replica's checkpoint carries (its index and parameters); raises if the
    checkpoint at ``path`` was written for another replica or other parameters."""
    identity = {"replica": index,
                "params": {k: float(np.asarray(v)) for k, v in params._asdict().items()}}
    if path is not None and os.path.exists(path):
        found = checkpoint.metadata(path)
        if found != identity:
            raise InvalidInputError(
                f"{path} was written for another replica or other parameters "
                f"({found} against {identity}); use another checkpoint folder")
    return identity


def _serve(task, send) -> None:
    try:
        send.send((True, _worker(task)))
    except BaseException as err:  # noqa: BLE001 -- reported to the parent, which raises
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
    record: Record | None = None,
    chunk_steps: int = 10_000,
    skin: float | None = None,
    check_dt: bool = True,
    checkpoint_dir: str | None = None,
    cluster=None,
) -> Ensemble:
    """Run independent replicas, spread over worker processes, one per core.

    particles: one ``Particles`` for all replicas, or a sequence (one per replica).
    params: a ``Params`` whose leaves may be 1-D arrays with one value per replica (as for
    ``initial_states``). ``record``: what each replica records (a :class:`wetjax.Record`).
    Returns one :class:`wetjax.RunResult` per replica, in order (an :class:`Ensemble`, a list
    that also says where each replica's last attempt started: ``resumed_from``).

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

    cluster: run every replica as one task of a Dask cluster instead of local processes (a
    ``distributed.Client``, or a scheduler address such as ``"tcp://head:8786"``; needs
    ``pip install -e ".[cluster]"``). The replicas are the same single-system runs, so their
    results equal the local ones bit for bit. With ``checkpoint_dir`` on a file system all
    workers see, a replica whose worker is lost is restarted by Dask on another worker from its
    last checkpoint (tested by killing a local worker mid-sweep). ``processes`` and ``cores``
    are the cluster's business then (start workers with one thread each:
    ``dask worker --nthreads 1 --nworkers <cores>``).
    """
    skin = DEFAULT_SKIN if skin is None else skin
    jobs, batch = _jobs(scene, particles, params, skin, check_dt)
    cores, processes = _placement(cores, processes, batch)
    state_kw = {"skin": skin, "check_dt": check_dt}
    run_kw = {"record": runner.checked_record(scene, record), "chunk_steps": chunk_steps}
    checkpoint_dir = _checkpoint_folder(checkpoint_dir, jobs)
    x64 = bool(jax.config.read("jax_enable_x64"))
    if cluster is not None:
        from . import cluster as engine

        found = engine.map_replicas(cluster, _cluster_task,
                                    [(scene, job, steps, state_kw, run_kw, checkpoint_dir, x64)
                                     for job in jobs])
        return _ensemble(scene, found, batch)
    tasks = [(cores[k % len(cores)], scene, jobs[k::processes], steps, state_kw, run_kw,
              checkpoint_dir, x64) for k in range(processes)]
    parts = _collect(_start_workers(tasks))
    return _ensemble(scene, [found for part in parts for found in part], batch)


def _jobs(scene, particles, params, skin: float, check_dt: bool) -> tuple[list, int]:
    """The replicas' (index, particles, parameters) and their number, every replica's input
    validated (raises InvalidInputError before any process starts)."""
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
    jobs = [(i, seq[i], _take(params, i, batch)) for i in range(batch)]
    for _, configuration, p in jobs:  # every replica's input, before any process starts
        runner.validate_input(scene, [configuration], p, skin, check_dt)
    return jobs, batch


def _placement(cores, processes, batch: int) -> tuple[list[int], int]:
    """The cores to use (default: all available) and the number of worker processes (at most
    one per core and per replica); raises InvalidInputError for unavailable cores."""
    cores = list(available_cores() if cores is None else cores)
    if not set(cores) <= set(available_cores()) or not cores:
        raise InvalidInputError(f"cores {cores} are not among the available cores "
                                f"{available_cores()}")
    processes = min(len(cores) if processes is None else int(processes), batch)
    if processes < 1:
        raise InvalidInputError(f"processes must be >= 1, got {processes}")
    return cores, processes


def _checkpoint_folder(checkpoint_dir, jobs) -> str | None:
    """The checkpoint folder as an absolute path, created (None without one); raises
    InvalidInputError if it holds a checkpoint of another replica or other parameters."""
    if checkpoint_dir is not None:
        checkpoint_dir = os.path.abspath(os.fspath(checkpoint_dir))
        os.makedirs(checkpoint_dir, exist_ok=True)
        for index, _, p in jobs:  # refuse a foreign checkpoint before any process starts
            _check_identity(_replica_path(checkpoint_dir, index), index, p)
    return checkpoint_dir


def _start_workers(tasks) -> list:
    """One spawned worker process per task, each confined to its task's core: returns
    [(process, the pipe its result comes back on)]."""
    # spawn, not fork: a forked child would inherit this process's already-started XLA runtime.
    # Each child gets WETJAX_CORES, which its `import wetjax` applies before jax starts.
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
    return workers


def _collect(workers) -> list:
    """Every worker's list of replica results, in worker order, each process joined; raises
    RuntimeError naming the failure if a worker failed or died."""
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
    return parts


class Ensemble(list):
    """The replicas' :class:`wetjax.RunResult` in order, and ``resumed_from``: the step each
    replica's last attempt started from (0: from its initial state; more: from its checkpoint,
    after an interruption or a lost worker)."""

    resumed_from: list[int]


def _ensemble(scene, found, batch: int) -> Ensemble:
    results = Ensemble([None] * batch)
    results.resumed_from = [0] * batch
    for index, packed, records, start in found:
        results[index] = RunResult(checkpoint.unpack(packed, scene), records)
        results.resumed_from[index] = start
    return results
