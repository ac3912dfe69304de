"""Running a scene file: build the disks, run the protocol stages, write outputs, checkpoint.

A job runs in chunks (``output.checkpoint_every`` / ``output.xyz_every`` steps, 10 000 by
default). After every chunk the recorded observables are appended to ``<out>/run.h5`` (H5MD),
snapshots go to ``<out>/snapshots.xyz`` (replica k of a sweep: ``snapshots_<k>.xyz``) and the
H5MD file, and at checkpoint steps the full state (Gear derivatives, bridge mask, neighbour
list, counters, books) is written atomically to ``<out>/checkpoint.npz`` together with where the
protocol stands (stage, step in stage) and how long every output was. ``resume=True`` loads that
checkpoint, cuts the outputs back to those lengths and continues: the continued run is
bit-identical to an uninterrupted one, and a run killed at any moment loses at most one
checkpoint interval. (There are no random numbers after preparation, so no RNG state is needed.)

Sweeps (``[sweep]``) run as one batched program: the cartesian product of the listed values,
one replica each. A swept field takes its swept value in every stage except the stages that
override that field themselves.
"""

from __future__ import annotations

import json
import math
import os
from typing import NamedTuple

import numpy as np

from ..errors import InvalidInputError
from ..model import stability
from ..model.boundaries import tallest
from ..model.parameters import Params
from ..sim.recording import concat
from ..sim.runner import Progress, initial_state, initial_states, run
from . import checkpoint, outputs
from .scenefile import SceneFileError, SceneSpec, dumps

DEFAULT_CHUNK = 10_000


class JobResult(NamedTuple):
    state: object  # the final SimState (batched for sweeps)
    records: dict  # everything recorded in this call (host arrays)
    out_dir: str
    files: dict  # name -> path of every output written


def boundary_and_particles(spec: SceneSpec, points: list[dict]):
    seeds = [p.get("seed") for p in points]
    if all(s is None for s in seeds):
        particles, boundary = spec.build()
        return boundary, particles
    built = {s: spec.build(seed=s) for s in dict.fromkeys(seeds)}
    boundaries = [b for _, b in built.values()]
    return tallest(boundaries), [built[s][0] for s in seeds]


def stage_parameters(spec: SceneSpec, points: list[dict]) -> list[Params]:
    """The parameters of every stage, with swept fields as arrays over the replicas."""
    base = spec.stage_params()
    if points == [{}]:
        return base
    out = []
    for k, params in enumerate(base):
        fields = params._asdict()
        for key in points[0]:
            if key == "seed":
                continue
            name = "tilt" if key == "tilt_deg" else key
            overridden = any(name in s.parameters or (name == "tilt" and "tilt_deg" in
                                                      s.parameters)
                             for s in spec.stages[:k + 1])
            if not overridden:
                values = [p[key] for p in points]
                fields[name] = np.radians(values) if key == "tilt_deg" else np.asarray(
                    values, float)
        out.append(Params(**fields))
    return out


def plan(spec: SceneSpec) -> tuple[int, list[int]]:
    """(chunk length, steps per stage) in steps; stage lengths are rounded to whole record
    intervals."""
    every = spec.record_every or 1
    intervals = [spec.output.get(k, 0) for k in ("checkpoint_every", "xyz_every")]
    chunk = math.gcd(*[i for i in intervals if i]) if any(intervals) else DEFAULT_CHUNK
    if chunk % every:
        key = "output.checkpoint_every" if intervals[0] else "output.xyz_every"
        raise SceneFileError(key, f"output intervals must be multiples of record.every = {every}")
    stage_params = spec.stage_params()
    steps = []
    for stage, params in zip(spec.stages, stage_params, strict=True):
        n = max(1, int(round(stage.duration / float(params.dt) / every))) * every
        steps.append(n)
    return chunk, steps


def run_job(spec: SceneSpec, out_dir: str, *, resume: bool = False, progress: bool = True,
            max_chunks: int | None = None) -> JobResult:
    """Run ``spec`` writing into ``out_dir``. ``max_chunks`` stops after that many chunks (for
    tests of interrupted runs); ``progress`` shows a bar on interactive terminals."""
    os.makedirs(out_dir, exist_ok=True)
    points = spec.sweep_points()
    boundary, particles = boundary_and_particles(spec, points)
    scene = spec.scene(boundary)
    params_by_stage = stage_parameters(spec, points)
    chunk, stage_steps = plan(spec)
    for params in params_by_stage:  # every stage's dt is checked before anything compiles
        one = particles if not isinstance(particles, list) else particles[0]
        stability.check_time_step(scene, one, params)
    max_sc = max(float(np.max(np.asarray(p.rupture_separation))) for p in params_by_stage)
    batch = len(points)
    ckpt_path = os.path.join(out_dir, "checkpoint.npz")
    h5_path = os.path.join(out_dir, "run.h5")
    xyz_paths = ([os.path.join(out_dir, "snapshots.xyz")] if batch == 1 else
                 [os.path.join(out_dir, f"snapshots_{k}.xyz") for k in range(batch)])
    files = {"h5md": h5_path, "xyz": xyz_paths, "checkpoint": ckpt_path,
             "scene": os.path.join(out_dir, "scene.toml")}
    toml_text = dumps(spec)

    if resume:
        if not os.path.exists(ckpt_path):
            raise InvalidInputError(f"nothing to resume: {ckpt_path} does not exist")
        state = checkpoint.load(ckpt_path, scene)
        meta = checkpoint.metadata(ckpt_path)
        if meta.get("scene_toml") != toml_text:
            raise InvalidInputError("the checkpoint was written by a different scene file")
        stage, done_in_stage = meta["stage"], meta["done_in_stage"]
        writer = outputs.H5MDWriter(h5_path, boundary, toml_text, mode="a")
        writer.truncate(meta["h5md_counts"])
        for path, size in zip(xyz_paths, meta["xyz_bytes"], strict=True):
            with open(path, "r+") as f:
                f.truncate(size)
    else:
        if batch == 1:
            state = initial_state(scene, particles, params_by_stage[0],
                                  max_rupture_separation=max_sc)
        else:
            state = initial_states(scene, particles, params_by_stage[0], batch_size=batch,
                                   max_rupture_separation=max_sc)
        stage, done_in_stage = 0, 0
        writer = outputs.H5MDWriter(h5_path, boundary, toml_text, mode="w")
        for path in xyz_paths:
            open(path, "w").close()
        with open(files["scene"], "w") as f:
            f.write(toml_text)

    n_disks = state.n * max(batch, 1)
    total = sum(stage_steps)
    bar = Progress(progress, total, n_disks, done=sum(stage_steps[:stage]) + done_in_stage)
    record = spec.recording()
    records: list[dict] = []
    xyz_every = spec.output.get("xyz_every", 0)
    ckpt_every = spec.output.get("checkpoint_every", 0)
    where = {"stage": stage, "done": done_in_stage, "chunks": 0}

    def after_chunk(state, recs) -> bool:
        """Outputs and checkpoints after every chunk; True stops the job (``max_chunks``)."""
        stage, steps = where["stage"], stage_steps[where["stage"]]
        done_in_stage = where["done"] = int(np.max(np.asarray(state.step))) - where["origin"]
        if spec.record:
            writer.observables(recs)
            records.append(recs)
        global_step = sum(stage_steps[:stage]) + done_in_stage
        last = stage == len(stage_steps) - 1 and done_in_stage == steps
        if (xyz_every and global_step % xyz_every == 0) or last:
            writer.frame(state)
            for k, path in enumerate(xyz_paths):
                outputs.write_xyz(path, boundary, state, append=True,
                                  replica=k if batch > 1 else None)
        if (ckpt_every and global_step % ckpt_every == 0) or last:
            writer.flush()
            next_stage, next_done = (stage, done_in_stage)
            if done_in_stage == steps:
                next_stage, next_done = stage + 1, 0
            checkpoint.save(ckpt_path, state, {
                "scene_toml": toml_text, "stage": next_stage,
                "done_in_stage": next_done, "global_step": global_step,
                "h5md_counts": writer.counts(),
                "xyz_bytes": [os.path.getsize(p) for p in xyz_paths]})
        where["chunks"] += 1
        return max_chunks is not None and where["chunks"] >= max_chunks

    try:
        while where["stage"] < len(stage_steps):
            stage = where["stage"]
            left = stage_steps[stage] - where["done"]
            # the step counter at which this stage began (a resumed stage began earlier)
            where["origin"] = int(np.max(np.asarray(state.step))) - where["done"]
            state = run(scene, state, params_by_stage[stage], left, record, chunk_steps=chunk,
                        progress=bar, on_chunk=after_chunk).state
            if max_chunks is not None and where["chunks"] >= max_chunks:
                return JobResult(state, concat(records, batch > 1), out_dir, files)
            where["stage"], where["done"] = stage + 1, 0
    finally:
        writer.close()
    summary = {"scene": spec.name, "replicas": batch, "steps": total,
               "final_time": float(np.max(np.asarray(state.time))), "files": files}
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    return JobResult(state, concat(records, batch > 1), out_dir, files)
