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
one replica each. A swept field takes its swept value until the first stage that sets that
field itself (stage overrides accumulate); a sweep the first stage would override is refused.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import time
from typing import NamedTuple

import h5py
import numpy as np

from ..errors import (
    EnergyGrowthError,
    FlowTooFastError,
    InvalidInputError,
    LostBridgeError,
    RunFailedError,
    UnstableRunError,
)
from ..io import checkpoint, outputs
from ..model.boundaries import tallest
from ..model.parameters import Params, validate_params
from ..sim.recording import concat
from ..sim.runner import DEFAULT_SKIN, Progress, initial_state, initial_states, validate_input
from ..sim.stages import Stage, StageHooks, plan_rupture_separation, run_stages
from .scenefile import SceneFileError, SceneSpec, dumps, loads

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
            if not any(s.sets(key) for s in spec.stages[:k + 1]):
                values = np.asarray([p[key] for p in points], float)
                if len(points) == 1:  # one point runs unbatched: scalar parameters
                    values = values[0]
                fields[name] = np.radians(values) if key == "tilt_deg" else values
        out.append(Params(**fields))
    return out


def plan(spec: SceneSpec) -> tuple[int, list[int]]:
    """(chunk length, steps per stage) in steps. A stage whose duration is not a whole number of
    record intervals is refused with the nearest valid durations."""
    every = spec.record_every or 1
    intervals = [spec.output.get(k, 0) for k in ("checkpoint_every", "xyz_every")]
    chunk = math.gcd(*[i for i in intervals if i]) if any(intervals) else DEFAULT_CHUNK
    if chunk % every:
        key = "output.checkpoint_every" if intervals[0] else "output.xyz_every"
        raise SceneFileError(key, f"output intervals must be multiples of record.every = {every}")
    stage_params = spec.stage_params()
    steps = []
    for k, (stage, params) in enumerate(zip(spec.stages, stage_params, strict=True)):
        dt = float(params.dt)
        intervals = stage.duration / dt / every
        n = round(intervals)
        if n < 1 or abs(intervals - n) > 1e-6 * max(1.0, intervals):
            # run what the file says or refuse: never a silently rounded stage
            lo, hi = max(1, math.floor(intervals)), max(1, math.ceil(intervals))
            nearest = sorted({lo * every * dt, hi * every * dt})
            raise SceneFileError(
                f"stages[{k}].duration",
                f"{stage.duration:g} is not a whole number of record intervals ({every} steps "
                f"of dt = {dt:g}); use " + " or ".join(f"{d:.10g}" for d in nearest))
        steps.append(n * every)
    return chunk, steps


def _check_stages(spec: SceneSpec, params_by_stage, check) -> None:
    """``check(params)`` for every stage, its error re-raised under the stage's name."""
    for k, params in enumerate(params_by_stage):
        try:
            check(params)
        except InvalidInputError as err:
            raise SceneFileError(f"stages[{k}] ({spec.stages[k].name})", str(err)) from None


def _checked(spec: SceneSpec):
    """(points, boundary, particles, scene, parameters per stage, chunk, steps per stage), after
    every check that can run before anything compiles."""
    points = spec.sweep_points()
    boundary, particles = boundary_and_particles(spec, points)
    scene = spec.scene(boundary)
    params_by_stage = stage_parameters(spec, points)
    seq = particles if isinstance(particles, list) else [particles]
    # parameters, configurations and the dt guard of every stage
    _check_stages(spec, params_by_stage,
                  lambda params: validate_input(scene, seq, params, DEFAULT_SKIN, True,
                                                spec.max_overlap))
    chunk, stage_steps = plan(spec)
    average, averaged = spec.averaging()
    for k, stage in enumerate(spec.stages):
        if average is not None and stage.source in averaged:
            try:
                average.check(scene, stage_steps[k])
            except InvalidInputError as err:
                raise SceneFileError(f"stages[{k}] ({stage.name})", str(err)) from None
            if stage_steps[k] % average.sample_every or chunk % average.sample_every:
                raise SceneFileError(f"stages[{k}] ({stage.name})", f"its {stage_steps[k]} steps "
                                     f"and the chunks of {chunk} steps must be whole numbers of "
                                     f"average.sample_every = {average.sample_every} steps")
    return points, boundary, particles, scene, params_by_stage, chunk, stage_steps


# builders that prepare their disks by simulating (so building them compiles and runs)
SIMULATING_BUILDERS = ("sedimented_pile", "dense_packing", "isochoric_packing")


def validate(spec: SceneSpec) -> list[str]:
    """Check a scene file as a run would before it compiles, and say what it would run. A
    builder that prepares its disks by simulation is not run: its parameters and the stages are
    checked, the disks themselves when the job runs."""
    points = spec.sweep_points()
    builder = spec.geometry["builder"]
    lines = []
    if builder in SIMULATING_BUILDERS:
        _check_stages(spec, stage_parameters(spec, points), validate_params)
        chunk, stage_steps = plan(spec)
        disks = f"disks prepared by {builder} when the job runs (not checked here)"
    else:
        points, boundary, particles, scene, _, chunk, stage_steps = _checked(spec)
        one = particles[0] if isinstance(particles, list) else particles
        disks = f"{one.n} disks ({int(np.sum(one.mobile))} mobile) in a {boundary}"
    params = spec.stage_params()
    lines.append(f"{spec.name}: valid; {len(points)} replica(s); {disks}")
    for stage, steps, p in zip(spec.stages, stage_steps, params, strict=True):
        lines.append(f"  stage {stage.name}: {steps} steps of dt = {float(p.dt):g} "
                     f"(t = {steps * float(p.dt):g})")
    record = spec.recording()
    lines.append(f"  records: {', '.join(record.observables) or 'time and step only'}"
                 + (f" every {record.every} steps" if record.every else " once per chunk"))
    average, averaged = spec.averaging()
    if average is not None:
        names = ", ".join(average.names)
        lines.append(f"  averages: {names}, sampled every {average.sample_every} steps, windows "
                     f"of {average.window} steps ({average.blocks} blocks) in stage(s) "
                     f"{', '.join(averaged)}")
    lines.append(f"  chunks of {chunk} steps; outputs: {dict(spec.output) or 'defaults'}")
    return lines


def _placement(placement: str | None) -> str:
    """The cores this process runs on, and how they were chosen (the command line says)."""
    where = ",".join(str(c) for c in sorted(os.sched_getaffinity(0)))
    return f"{where} ({placement})" if placement else where


LAST_GOOD = "last_good_state.npz"
MANIFEST = "wetjax-files.json"
"""The names of the files wetjax wrote in a run folder (the job's and render's): what --force
removes before a new job writes there, and nothing else."""
BOUNDARY = "boundary.json"
JOB_FILES = ("run.h5", "checkpoint.npz", "checkpoint.prev.npz", "scene.toml", "log.txt",
             "summary.json", LAST_GOOD, BOUNDARY, MANIFEST)
RENDER_FILES = ("snapshot.png", "movie.gif", "movie.mp4", "profiles.png",
                "averaged_profiles.png")
# what a wetjax job or render writes, for folders made before the manifest existed: the names
# above and the snapshots (one file, or one per replica)
_KNOWN = re.compile("|".join([r"snapshots(_\d+)?\.xyz",
                              *(re.escape(n) for n in JOB_FILES + RENDER_FILES
                                if n != MANIFEST)]))


def job_files(out_dir: str) -> list[str]:
    """The files of ``out_dir`` that wetjax wrote: those its manifest names, or (a folder
    without one) those whose names only wetjax gives."""
    path = os.path.join(out_dir, MANIFEST)
    if os.path.exists(path):
        with open(path) as f:
            names = json.load(f)["files"]
    else:
        names = [n for n in os.listdir(out_dir) if _KNOWN.fullmatch(n)]
    return sorted(n for n in set(names) if os.path.isfile(os.path.join(out_dir, n)))


def remove_job_files(out_dir: str) -> list[str]:
    """Remove what a wetjax job (and render) wrote in ``out_dir``; other files stay."""
    gone = job_files(out_dir) if os.path.isdir(out_dir) else []
    for name in gone:
        os.remove(os.path.join(out_dir, name))
    return gone


def record_files(out_dir: str, names: list[str]) -> None:
    """Add ``names`` to the folder's manifest (atomically)."""
    path = os.path.join(out_dir, MANIFEST)
    old = []
    if os.path.exists(path):
        with open(path) as f:
            old = json.load(f)["files"]
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump({"files": sorted(set(old) | set(names))}, f, indent=1)
    os.replace(tmp, path)


def write_boundary(out_dir: str, boundary) -> None:
    """The run's boundary as JSON, so that pictures need not rebuild the geometry (a
    sedimented pile's preparation is a simulation)."""
    data = {"kind": type(boundary).__name__, **dataclasses.asdict(boundary)}
    with open(os.path.join(out_dir, BOUNDARY), "w") as f:
        json.dump(data, f, indent=1)


def read_boundary(out_dir: str):
    """The boundary :func:`write_boundary` stored, or None (a folder from before)."""
    path = os.path.join(out_dir, BOUNDARY)
    if not os.path.exists(path):
        return None
    from ..model import boundaries

    with open(path) as f:
        data = json.load(f)
    kind = data.pop("kind")
    return getattr(boundaries, kind)(**data)
LOG = "log.txt"
# observables with one number per record, which the log shows
SCALAR_OBSERVABLES = ("kinetic_energy", "potential_energy", "total_energy", "energy_injected",
                      "energy_dissipated", "granular_temperature", "bridges", "bridges_formed",
                      "bridges_ruptured", "rupture_clock")


def check_folder(out_dir: str, resume: bool, force: bool) -> None:
    """Refuse to write into a folder that holds anything, unless resuming or told to."""
    if resume or not os.path.exists(out_dir):
        return
    if not os.path.isdir(out_dir):
        raise InvalidInputError(f"--out {out_dir} exists and is not a folder")
    present = sorted(os.listdir(out_dir))
    if present and not force:
        shown = ", ".join(present[:4]) + (", ..." if len(present) > 4 else "")
        raise InvalidInputError(
            f"{out_dir} is not empty ({shown}): it may hold another run. Use --resume to "
            "continue the run there, --force to replace wetjax's files in it, or another --out")


def _verify_outputs(h5_path: str, xyz_paths: list[str], meta: dict, used: str) -> None:
    """Before a resume: every output the checkpoint refers to is there and at least as long as
    it was then (a shorter one would be padded or silently lack frames)."""
    if not os.path.exists(h5_path):
        raise InvalidInputError(
            f"cannot resume: {h5_path} is missing, but {used} refers to its frames and records; "
            "restore it, or start the run again with --force")
    with h5py.File(h5_path, "r") as f:
        have = {path: int(f[path]["step"].shape[0]) for path in meta["h5md_counts"] if path in f}
    short = {k: (have.get(k, 0), n) for k, n in meta["h5md_counts"].items() if have.get(k, 0) < n}
    if short:
        key, (got, want) = next(iter(short.items()))
        raise InvalidInputError(
            f"cannot resume: {h5_path} holds {got} rows of {key}, but {used} was written after "
            f"{want}; the file was changed or truncated. Restore it, or start again with --force")
    for path, size in zip(xyz_paths, meta["xyz_bytes"], strict=True):
        found = os.path.getsize(path) if os.path.exists(path) else None
        if found is None or found < size:
            raise InvalidInputError(
                f"cannot resume: {path} is {'missing' if found is None else f'{found} bytes'}, "
                f"but {used} was written when it had {size}; restore it, or start again with "
                "--force")


def _extended(spec: SceneSpec, meta: dict, used: str, stage: int, done_in_stage: int,
               notes: list) -> tuple[int, int]:
    """Where a run written by an earlier scene file stands in ``spec``, if ``spec`` only makes
    its last stage longer (else an error saying what differs)."""
    old = loads(meta["scene_toml"])
    last = len(spec.stages) - 1
    same_rest = (old.to_dict() | {"stages": None}) == (spec.to_dict() | {"stages": None}) and \
        len(old.stages) == len(spec.stages) and old.stages[:last] == spec.stages[:last] and \
        old.stages[last].name == spec.stages[last].name and \
        old.stages[last].parameters == spec.stages[last].parameters
    if not same_rest or spec.stages[last].duration <= old.stages[last].duration:
        raise InvalidInputError(
            f"cannot extend: {used} was written by a scene file that differs from this one in "
            "more than a longer last stage")
    old_steps = plan(old)[1][last]
    if stage > last:  # the run had finished: it stands at the end of its old last stage
        stage, done_in_stage = last, old_steps
    notes.append(f"extending stage '{spec.stages[last].name}' from t = "
                 f"{old.stages[last].duration:g} to {spec.stages[last].duration:g}")
    return stage, done_in_stage


class _Paths(NamedTuple):
    """The files of a job's folder."""

    checkpoint: str
    h5: str
    xyz: list[str]
    scene: str
    log: str

    @classmethod
    def of(cls, out_dir: str, batch: int) -> _Paths:
        xyz = ([os.path.join(out_dir, "snapshots.xyz")] if batch == 1 else
               [os.path.join(out_dir, f"snapshots_{k}.xyz") for k in range(batch)])
        return cls(os.path.join(out_dir, "checkpoint.npz"), os.path.join(out_dir, "run.h5"),
                   xyz, os.path.join(out_dir, "scene.toml"), os.path.join(out_dir, LOG))

    def files(self) -> dict:
        return {"h5md": self.h5, "xyz": self.xyz, "checkpoint": self.checkpoint,
                "scene": self.scene, "log": self.log}


def _resumed(spec: SceneSpec, paths: _Paths, boundary, points, toml_text: str, extend: bool,
             notes: list, scene):
    """(state, writer, (stage, done in stage), checkpoint metadata, checkpoint used) of a run
    continued from its checkpoint, its outputs cut back to the checkpoint's lengths."""
    if not (os.path.exists(paths.checkpoint)
            or os.path.exists(checkpoint.previous_path(paths.checkpoint))):
        raise InvalidInputError(f"nothing to resume: {paths.checkpoint} does not exist (the run "
                                "stopped before its first checkpoint); --force starts over")
    removed = checkpoint.remove_temporaries(os.path.dirname(paths.checkpoint))
    if removed:
        notes.append(f"removed {len(removed)} temporary file(s) of an interrupted save")
    try:
        state, meta, used, note = checkpoint.load_latest(paths.checkpoint, scene)
    except checkpoint.DamagedCheckpointError as err:
        raise InvalidInputError(f"cannot resume: {err}, and there is no previous "
                                "checkpoint to fall back to") from None
    if note:
        notes.append(note)
    stage, done_in_stage = meta["stage"], meta["done_in_stage"]
    if meta.get("scene_toml") != toml_text:
        if not extend:
            raise InvalidInputError(f"cannot resume: {used} was written by a different "
                                    "scene file (--extend continues one whose last stage "
                                    "got longer)")
        stage, done_in_stage = _extended(spec, meta, used, stage, done_in_stage, notes)
    _verify_outputs(paths.h5, paths.xyz, meta, used)
    writer = outputs.H5MDWriter(paths.h5, boundary, toml_text, mode="a",
                                replica_parameters=points)
    if meta.get("scene_toml") != toml_text:  # extended: the run's file is now this one
        writer.file["parameters/wetjax"].attrs["scene_toml"] = toml_text
        with open(paths.scene, "w") as f:
            f.write(toml_text)
    writer.truncate(meta["h5md_counts"])
    for path, size in zip(paths.xyz, meta["xyz_bytes"], strict=True):
        with open(path, "r+") as f:
            f.truncate(size)
    return state, writer, (stage, done_in_stage), meta, used


def _started(spec: SceneSpec, out_dir: str, paths: _Paths, checked, toml_text: str):
    """(initial state, writer) of a new run: the state built (before any file is touched), the
    folder's earlier job files removed (``--force``: only those), the outputs opened."""
    points, boundary, particles, scene, params_by_stage = checked[:5]
    created = not os.path.exists(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    reach = plan_rupture_separation(params_by_stage)
    try:
        if len(points) == 1:
            state = initial_state(scene, particles, params_by_stage[0],
                                  max_rupture_separation=reach, max_overlap=spec.max_overlap)
        else:
            state = initial_states(scene, particles, params_by_stage[0],
                                   batch_size=len(points), max_rupture_separation=reach,
                                   max_overlap=spec.max_overlap)
    except BaseException:
        if created and not os.listdir(out_dir):
            os.rmdir(out_dir)  # leave no empty folder behind
        raise
    remove_job_files(out_dir)  # --force: the replaced job's files, nothing else
    checkpoint.remove_temporaries(out_dir)
    record_files(out_dir, [os.path.basename(p) for p in paths.xyz] + list(JOB_FILES))
    write_boundary(out_dir, boundary)
    writer = outputs.H5MDWriter(paths.h5, boundary, toml_text, mode="w",
                                replica_parameters=points)
    for path in paths.xyz:
        open(path, "w").close()
    with open(paths.scene, "w") as f:
        f.write(toml_text)
    return state, writer


def _failure_cause(err: Exception) -> str:
    """What a stopped run's error says happened, for the job's one line."""
    if isinstance(err, EnergyGrowthError):
        return (f"the run created energy ({err.created:.3g} beyond the books between steps "
                f"{err.step} and {err.end_step}; try a smaller dt)")
    if isinstance(err, FlowTooFastError):
        return (f"the flow outgrew the time step (disks at relative speeds up to "
                f"{err.speed:.3g}; run on with dt <= {err.safe_dt:.3g})")
    if isinstance(err, UnstableRunError):
        return ("the run became unstable (non-finite values or a disk jumping more than its "
                "radius in one step; try a smaller dt)")
    return ("a bridged pair left the neighbour list (a disk moved further than the list's "
            "skin in one rebuild interval; try a smaller dt)")


class _JobHooks(StageHooks):
    """A job's work between chunks: records and frames into the outputs, checkpoints, the log,
    and after a failure the last good state on disk."""

    def __init__(self, spec: SceneSpec, paths: _Paths, writer, boundary, points, stage_steps,
                 toml_text: str, max_chunks: int | None, stop, n_disks: int):
        self.spec, self.paths, self.writer = spec, paths, writer
        self.boundary, self.points, self.stage_steps = boundary, points, stage_steps
        self.toml_text, self.max_chunks, self.stop = toml_text, max_chunks, stop
        self.batch, self.n_disks = len(points), n_disks
        self.record_on = bool(spec.record)
        self.scalars = [n for n in spec.record if n in SCALAR_OBSERVABLES]
        self.xyz_every = spec.output.get("xyz_every", 0)
        self.ckpt_every = spec.output.get("checkpoint_every", 0)
        self.records: list[dict] = []
        self.stage, self.done, self.chunks, self.rows = 0, 0, 0, 0
        self.origin = self.logged = 0
        self.interrupted = False
        self.resume_windows = None  # the open windows of a resumed stage (its checkpoint's)
        self.log = None
        self.start = self.clock = time.perf_counter()

    def open_log(self, resumed_from: str | None, placement: str | None) -> None:
        total = sum(self.stage_steps)
        self.log = open(self.paths.log, "a" if resumed_from else "w")
        if resumed_from:
            self.log.write(f"# resumed at step {self.global_step()} from {resumed_from}; lines "
                           "after that step above were written before the interruption; cores "
                           f"{_placement(placement)}\n")
        else:
            self.log.write(
                f"# {self.spec.name}: {self.batch} replica(s), {self.n_disks} disks, {total} "
                "steps; disk-steps/s over each chunk (the first includes compilation); "
                "observables: the last record of the chunk (maximum over replicas); cores "
                f"{_placement(placement)}\n")
            self.log.write("# " + " ".join(["step", "time", "stage", "wall_s",
                                           "disk_steps_per_s", *self.scalars]) + "\n")
        self.log.flush()

    def close(self) -> None:
        self.writer.close()
        if self.log is not None:
            self.log.close()

    def global_step(self) -> int:
        return sum(self.stage_steps[:self.stage]) + self.done

    def write_frame(self, state) -> None:
        self.writer.frame(state)
        batched = self.batch > 1
        for k, path in enumerate(self.paths.xyz):
            labels = ({"replica": k, "parameters": outputs.parameter_label(self.points[k])}
                      if batched else None)
            outputs.write_xyz(path, self.boundary, state, append=True,
                              replica=k if batched else None, labels=labels)

    def sync_outputs(self) -> None:
        """Outputs on the disk before a checkpoint that refers to their lengths."""
        self.writer.flush()
        for path in [self.paths.h5, *self.paths.xyz]:
            checkpoint.fsync_path(path)

    def stage_started(self, index, state, done, averager) -> None:
        self.stage, self.done, self.rows, self.logged = index, done, 0, done
        # the step counter at which this stage began (a resumed stage began earlier)
        self.origin = int(np.max(np.asarray(state.step))) - done
        if averager is not None and self.resume_windows is not None and done:
            averager.restore(self.resume_windows)  # the open windows at the checkpoint
        self.resume_windows = None

    def chunk_done(self, index, state, recs, averager) -> bool:
        steps = self.stage_steps[index]
        self.done = int(np.max(np.asarray(state.step))) - self.origin
        if self.record_on:
            self.writer.observables(recs)
            self.records.append(recs)
            self.rows += int(np.shape(recs["step"])[-1])
        global_step = self.global_step()
        last = index == len(self.stage_steps) - 1 and self.done == steps
        if (self.xyz_every and global_step % self.xyz_every == 0) or last:
            self.write_frame(state)
        if averager is not None:
            self.writer.averages(averager.pop_fresh(), self.spec.stages[index].source)
        self.interrupted = self.stop is not None and bool(self.stop())
        if (self.ckpt_every and global_step % self.ckpt_every == 0) or last or self.interrupted:
            self.checkpoint(state, averager)
        self.log_chunk(state, recs)
        self.chunks += 1
        return self.interrupted or (self.max_chunks is not None
                                    and self.chunks >= self.max_chunks)

    def checkpoint(self, state, averager) -> None:
        self.sync_outputs()
        stage, done = self.stage, self.done
        if done == self.stage_steps[stage]:  # the stage is over: the next one is due
            stage, done = stage + 1, 0
        checkpoint.save(self.paths.checkpoint, state, {
            "scene_toml": self.toml_text, "stage": stage, "done_in_stage": done,
            "global_step": self.global_step(), "h5md_counts": self.writer.counts(),
            "xyz_bytes": [os.path.getsize(p) for p in self.paths.xyz],
            # the open windows of a stage that goes on after this checkpoint
            "averager": (averager.pack() if averager is not None and stage == self.stage
                         else None)}, keep_previous=True)

    def log_chunk(self, state, recs) -> None:
        now = time.perf_counter()
        rate = (self.done - self.logged) * self.n_disks
        values = [float(np.max(np.asarray(recs[n])[..., -1])) for n in self.scalars
                  if n in recs]
        self.log.write(" ".join([str(self.global_step()),
                                 f"{float(np.max(np.asarray(state.time))):.8g}",
                                 self.spec.stages[self.stage].name.replace(" ", "_"),
                                 f"{now - self.start:.3f}",
                                 f"{rate / max(now - self.clock, 1e-9):.4g}",
                                 *(f"{v:.8g}" for v in values)]) + "\n")
        self.log.flush()
        self.clock, self.logged = now, self.done

    def failed(self, err, out_dir: str):
        """Write what the stopped run had (records up to the failure, the last good state as a
        frame and a checkpoint file), then raise one line saying what happened and where."""
        last = err.last_good_state
        if self.record_on and err.records:
            axis = 1 if self.batch > 1 else 0
            rest = {k: np.take(np.asarray(v), np.arange(self.rows, np.shape(v)[axis]),
                               axis=axis) for k, v in err.records.items()}
            if np.size(rest["step"]):
                self.writer.observables(rest)
                self.records.append(rest)
        step = int(np.max(np.asarray(last.step)))
        t_fail = float(np.max(np.asarray(last.time)))
        self.write_frame(last)
        self.sync_outputs()
        cause = _failure_cause(err)
        path = os.path.join(out_dir, LAST_GOOD)
        checkpoint.save(path, last, {"scene_toml": self.toml_text, "cause": cause,
                                     "stage": self.stage, "global_step": step})
        raise RunFailedError(
            f"{self.spec.name}: {cause} after step {step} (t = {t_fail:.6g}) in stage "
            f"'{self.spec.stages[self.stage].name}'; the last good state is in {path}, the "
            f"records up to it in {self.paths.h5}", step, t_fail, path) from None


def run_job(spec: SceneSpec, out_dir: str, *, resume: bool = False, force: bool = False,
            extend: bool = False, progress: bool = True, max_chunks: int | None = None,
            notes=None, placement: str | None = None, stop=None) -> JobResult:
    """Run ``spec`` writing into ``out_dir``: its stages as a plan through
    :func:`~wetjax.sim.stages.run_stages`, the outputs and checkpoints in its hooks.

    A folder that holds anything is refused unless ``resume`` (continue the run there, after
    checking that its outputs are as the checkpoint left them) or ``force`` (replace the files a
    job writes). If the run stops (instability, a lost bridge) the last good state is written to
    ``last_good_state.npz`` and the records up to it to ``run.h5``, then :class:`RunFailedError`
    says where. ``max_chunks`` stops after that many chunks (for tests of interrupted runs);
    ``progress`` shows a bar on interactive terminals; ``notes`` (a list) collects what the job
    wants the user to know (a fallback to the previous checkpoint, removed temporaries);
    ``placement`` says how the caller chose its cores (for the log). ``stop()`` is asked after
    every chunk; when it says True the job writes a checkpoint there and raises
    :class:`KeyboardInterrupt` (the command line's Ctrl-C: a flag set by its signal handler, so
    that the interrupt never lands inside a library call or a garbage-collector callback, where
    Python swallows it).
    ``extend`` (with ``resume``): ``spec`` may differ from the run's scene file in a longer last
    stage only, and the run continues to its new end (a finished run too)."""
    notes = [] if notes is None else notes
    checked = _checked(spec)
    points, boundary, _, scene, params_by_stage, chunk, stage_steps = checked
    batch = len(points)
    check_folder(out_dir, resume, force)
    paths = _Paths.of(out_dir, batch)
    toml_text = dumps(spec)
    meta, used = {}, None
    if resume:
        state, writer, (stage, done), meta, used = _resumed(spec, paths, boundary, points,
                                                            toml_text, extend, notes, scene)
    else:
        state, writer = _started(spec, out_dir, paths, checked, toml_text)
        stage, done = 0, 0
    n_disks = state.n * max(batch, 1)
    hooks = _JobHooks(spec, paths, writer, boundary, points, stage_steps, toml_text,
                      max_chunks, stop, n_disks)
    hooks.stage, hooks.done, hooks.resume_windows = stage, done, meta.get("averager")
    average, averaged = spec.averaging()
    plan = [Stage(steps, params, average if s.source in averaged else None)
            for s, steps, params in zip(spec.stages, stage_steps, params_by_stage, strict=True)]
    bar = Progress(progress, sum(stage_steps), n_disks, done=hooks.global_step())
    try:
        hooks.open_log(used, placement)
        if not resume:
            hooks.write_frame(state)  # the frame at t = 0
        try:
            state = run_stages(scene, state, plan, spec.recording(), chunk_steps=chunk,
                               progress=bar, hooks=hooks, start=(stage, done)).state
        except (EnergyGrowthError, FlowTooFastError, UnstableRunError, LostBridgeError) as err:
            hooks.failed(err, out_dir)
        finished = hooks.global_step() >= sum(stage_steps)
        if hooks.interrupted and not finished:
            raise KeyboardInterrupt  # after the checkpoint of the chunk that ended
        if not finished:  # max_chunks
            return JobResult(state, concat(hooks.records, batch > 1), out_dir, paths.files())
    finally:
        hooks.close()
    _write_summary(spec, out_dir, points, state, sum(stage_steps), paths.files())
    return JobResult(state, concat(hooks.records, batch > 1), out_dir, paths.files())


def _write_summary(spec: SceneSpec, out_dir: str, points, state, total: int, files) -> None:
    summary = {"scene": spec.name, "replicas": len(points), "steps": total,
               "final_time": float(np.max(np.asarray(state.time))), "files": files}
    if len(points) > 1:
        summary["replica_parameters"] = [{"replica": k, **point}
                                         for k, point in enumerate(points)]
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
