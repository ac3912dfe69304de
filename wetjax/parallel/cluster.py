"""Replica ensembles as tasks of a Dask cluster (``pip install -e ".[cluster]"``).

Why Dask (docs/design.md): it is pure Python and pip-installable wherever wetjax is; a
``LocalCluster`` of real worker processes tests the same code path on one machine; it reschedules
the tasks of a lost worker on its own (``distributed.scheduler.allowed-failures``); and on HPC
systems ``dask-jobqueue`` starts its workers as SLURM/PBS jobs. Each replica is one task, a
single-system run, so results do not depend on which worker ran it, and with a shared
checkpoint folder a restarted task resumes from the replica's last checkpoint.
"""

from __future__ import annotations

import json
import logging
import os
import uuid
from collections.abc import Callable, Sequence

import numpy as np

from ..errors import InvalidInputError

INSTALL = 'pip install -e ".[cluster]"  (or: pip install "dask[distributed]")'


def _distributed():
    try:
        import distributed
    except ImportError:
        raise InvalidInputError(f"running on a cluster needs Dask's distributed scheduler: "
                                f"{INSTALL}") from None
    return distributed


def client_for(cluster):
    """A ``distributed.Client`` for ``cluster``: a Client (returned as it is), or a scheduler
    address such as ``"tcp://head:8786"`` (connected here)."""
    distributed = _distributed()
    if isinstance(cluster, distributed.Client):
        return cluster
    if isinstance(cluster, str):
        try:
            return distributed.Client(cluster, timeout="30s")
        except OSError as err:
            raise InvalidInputError(f"cannot reach the Dask scheduler at {cluster!r}: {err}") \
                from None
    raise InvalidInputError(f"cluster must be a distributed.Client or a scheduler address, got "
                            f"{type(cluster).__name__}")


def map_replicas(cluster, task: Callable, arguments: Sequence[tuple]) -> list:
    """Run ``task(*args)`` for every tuple of ``arguments`` as one Dask task each and return
    their results in order. A task whose worker dies is rerun by Dask elsewhere; one that failed
    too often (or raised) is reported with the replica's position."""
    distributed = _distributed()
    client = client_for(cluster)
    owned = client is not cluster
    try:
        run_id = uuid.uuid4().hex[:8]  # task keys unique to this call
        futures = [client.submit(task, *args, pure=False, key=f"wetjax-replica-{k}-{run_id}")
                   for k, args in enumerate(arguments)]
        results = []
        for k, future in enumerate(futures):
            try:
                results.append(future.result())
            except distributed.KilledWorker as err:
                raise RuntimeError(
                    f"replica {k}: its worker died too often ({err}); the replicas' "
                    "checkpoints are kept: run again with the same checkpoint_dir to resume") \
                    from None
        return results
    finally:
        if owned:
            client.close()


def _sweep_task(spec, folder: str, force: bool, x64: bool) -> dict:
    """One sweep point as a job of its own in ``folder``: resumed from its checkpoint when one
    is there (a rerun after a lost worker, or a resumed sweep), else started afresh (replacing
    what an attempt of this sweep left before its first checkpoint)."""
    import jax

    jax.config.update("jax_enable_x64", x64)
    from ..io import checkpoint
    from ..jobs import job

    ckpt = os.path.join(folder, "checkpoint.npz")
    again = os.path.exists(ckpt) or os.path.exists(checkpoint.previous_path(ckpt))
    res = job.run_job(spec, folder, resume=again, force=force or not again, progress=False)
    return {"folder": folder, "time": float(np.max(np.asarray(res.state.time))),
            "resumed": again, "files": res.files}


def point_spec(spec, point: dict):
    """The scene file of one sweep point: the sweep reduced to that point's values."""
    from ..jobs import scenefile

    return scenefile.from_dict({**spec.to_dict(), "sweep": {k: [v] for k, v in point.items()}})


def run_sweep(spec, out_dir: str, cluster, *, resume: bool = False,
              force: bool = False) -> list[dict]:
    """A scene-file sweep with every point as one task of a Dask cluster: point k is the job
    ``wetjax run`` would run for that point alone, written to ``out_dir/replica-<k>/`` (its own
    run.h5, snapshots, checkpoint), so its outputs do not depend on the worker that ran it (and
    equal the single run's bit for bit; tested), and ``out_dir/sweep.json`` lists the points.

    ``out_dir`` must be empty (or ``force``: replace wetjax's files in it) unless ``resume``;
    with ``resume`` every point continues from its own checkpoint (finished ones are kept). A
    point whose worker is lost is rerun by Dask and resumes from its last checkpoint, which needs
    ``out_dir`` on a file system every worker sees."""
    import jax

    from ..jobs import job

    points = spec.sweep_points()
    job.check_folder(out_dir, resume, force)
    client = client_for(cluster)  # before anything is written: no folder for a failed connect
    try:
        os.makedirs(out_dir, exist_ok=True)
        folders = [os.path.join(os.path.abspath(out_dir), f"replica-{k}")
                   for k in range(len(points))]
        index = {"scene": spec.name, "points": [
            {"replica": k, "values": point, "folder": os.path.basename(folder)}
            for k, (point, folder) in enumerate(zip(points, folders, strict=True))]}
        with open(os.path.join(out_dir, "sweep.json"), "w") as fh:
            json.dump(index, fh, indent=1)
        x64 = bool(jax.config.read("jax_enable_x64"))
        return map_replicas(client, _sweep_task,
                            [(point_spec(spec, point), folder, force, x64)
                             for point, folder in zip(points, folders, strict=True)])
    finally:
        if client is not cluster:
            client.close()


def local_cluster(workers: int | None = None):
    """A Dask cluster on this machine: one single-threaded worker process per available core
    (``workers`` to choose), for ``--cluster local`` and tests."""
    distributed = _distributed()
    from .cores import available_cores

    workers = len(available_cores()) if workers is None else int(workers)
    if workers < 1:
        raise InvalidInputError(f"workers must be >= 1, got {workers}")
    cores = available_cores()
    local = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                     dashboard_address=None, silence_logs=logging.ERROR)
    with distributed.Client(local) as client:  # each worker on a core of its own, before JAX
        client.run(_pin_worker, cores)        # starts there (XLA sizes its pool then)
    return local


def _pin_worker(cores: list[int], dask_worker=None) -> None:
    from .cores import use_cores

    name = dask_worker.name
    use_cores({cores[int(name) % len(cores)] if isinstance(name, int) else cores[0]})
