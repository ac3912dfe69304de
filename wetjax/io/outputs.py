"""Files other tools read: extended XYZ snapshots (OVITO, ASE) and H5MD trajectories (HDF5).

Units are the thesis's rescaled units (section 1.2.4): length = mean disk diameter, mass = the
mass of a disk of unit area, time = sqrt(length mass / f_LB), force = f_LB. Positions are written
unwrapped in x (periodic images are applied by readers through the box/lattice).

Extended XYZ: one frame per snapshot, ``Properties=species:S:1:pos:R:3:radius:R:1:type:I:1:
mobile:I:1:bridges:I:1:velo:R:3:momenta:R:3`` with z = 0, ``Lattice`` = the periodic cell (x
width, y height, unit z), ``pbc`` ("T F F" for a channel, "T T F" for a periodic box), ``Time=``
(always a float) and, for a replica of a sweep, ``replica=`` and its swept ``parameters=``.
``species`` is ``X`` (the element-less placeholder that ASE and OVITO accept: a disk is not an
atom); the disk type is ``type`` (0 small, 1 large). ``velo`` is the velocity for OVITO;
``momenta`` equals it, because ASE derives velocities from momenta and its mass of ``X`` is 1,
so ``ase.io.read(...).get_velocities()`` gives the disks' velocities.

H5MD (version 1.1 layout): ``/h5md`` (creator, author, and ``modules/units``: unit strings
in the symbols ``d`` (mean disk diameter), ``m0`` (mass of a disk of unit area), ``fLB``
(capillary force) and ``t0`` = sqrt(d m0 / fLB)), ``/particles/<group>/{box, position, velocity,
radius, species, mobile, bridges}`` as time-dependent step/time/value groups, one particle group
per replica (``all`` for one system, ``replica_<k>`` for a batch, with its swept parameters as
the attribute ``parameters``), ``/observables/<name>/{step, time, value}`` (value shape (frames,
replicas, ...), with a ``unit`` where the observable has one) and ``/parameters/wetjax`` with the
scene file as TOML text and the unit legend. Datasets are resizable so that a resumed run
truncates them to its last checkpoint and appends.
"""

from __future__ import annotations

import os
from importlib.metadata import version
from typing import Any

import h5py
import numpy as np

from ..errors import InvalidInputError
from ..model.boundaries import Channel, PeriodicBox
from ..model.particles import Particles

# H5MD units-module strings (symbols defined in UNIT_LEGEND)
LENGTH_UNIT = "d"
TIME_UNIT = "t0"
VELOCITY_UNIT = "d t0-1"
ENERGY_UNIT = "fLB d"
STRESS_UNIT = "fLB d-1"  # force per length: the stress of a 2D system
POWER_UNIT = "fLB d t0-1"
RATE_UNIT = "t0-1"  # per unit time (ruptures per disk, shear rate; flow rate: disks per t0)
UNIT_LEGEND = ("d = mean disk diameter; m0 = mass of a disk of unit area; fLB = the capillary "
               "force f_LB; t0 = sqrt(d m0 / fLB) (thesis section 1.2.4)")
OBSERVABLE_UNITS = {
    "kinetic_energy": ENERGY_UNIT, "potential_energy": ENERGY_UNIT, "total_energy": ENERGY_UNIT,
    "energy_injected": ENERGY_UNIT, "energy_dissipated": ENERGY_UNIT,
    "granular_temperature": ENERGY_UNIT, "profile_temperature": ENERGY_UNIT,
    "center_of_mass": LENGTH_UNIT, "position": LENGTH_UNIT,
    "center_of_mass_velocity": VELOCITY_UNIT, "velocity": VELOCITY_UNIT,
    "profile_velocity": VELOCITY_UNIT,
    "stress": STRESS_UNIT, "stress_kinetic": STRESS_UNIT, "stress_static": STRESS_UNIT,
    "profile_stress": STRESS_UNIT,
    # averaged quantities (wetjax.Average) not recordable as observables
    "downhill_velocity": VELOCITY_UNIT, "delta_vy": VELOCITY_UNIT,
    "power_injected": POWER_UNIT, "power_dissipated": POWER_UNIT,
    "rupture_rate": RATE_UNIT, "profile_rupture_rate": RATE_UNIT,
    "profile_shear_rate": RATE_UNIT, "flow_rate": RATE_UNIT,
}  # the others (bridge counts, area fractions) are dimensionless: no unit attribute


def parameter_label(point: dict) -> str:
    """A sweep point as text (``gravity=0.5 tilt_deg=70``), for titles and file headers."""
    return " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in point.items())


def _replicas(state) -> int:
    return state.radius.shape[0] if state.batched else 0


def snapshot(state, replica: int | None = None) -> dict:
    """Host arrays of one system: position, velocity, radius, species, mobile, bridges per disk
    (0 for a dry state), time."""
    def pick(x):
        x = np.asarray(x)
        return x[replica] if replica is not None else x

    pos = pick(state.position)
    out = {"position": pos, "velocity": pick(state.velocity), "radius": pick(state.radius),
           "species": pick(state.species), "mobile": pick(state.mobile),
           "time": float(pick(state.time))}
    if state.bridges is not None:
        out["bridges"] = pick(state.bridges).sum(axis=1).astype(int)
    else:
        out["bridges"] = np.zeros(pos.shape[0], int)
    return out


def _lattice(boundary) -> tuple[str, str]:
    lx, ly = boundary.cell_box
    return f"{lx:.10g} 0 0 0 {ly:.10g} 0 0 0 1", "T T F" if boundary.periodic_y else "T F F"


def xyz_frame(boundary, snap: dict, labels: dict | None = None) -> str:
    """One extended-XYZ frame of a snapshot (see the module docstring); ``labels``: more
    key=value pairs for the comment line (a replica's index and swept parameters)."""
    lattice, pbc = _lattice(boundary)
    n = snap["position"].shape[0]
    time = float(snap["time"])
    extra = "".join(f' {k}="{v}"' if isinstance(v, str) else f" {k}={v}"
                    for k, v in (labels or {}).items())
    head = (f'{n}\nLattice="{lattice}" Properties=species:S:1:pos:R:3:radius:R:1:type:I:1:'
            f'mobile:I:1:bridges:I:1:velo:R:3:momenta:R:3 Time={time!r} pbc="{pbc}" '
            f'units="length=mean disk diameter, time={TIME_UNIT}"{extra}\n')
    lines = []
    for k in range(n):
        x, y = snap["position"][k]
        vx, vy = snap["velocity"][k]
        v = f"{vx:.12g} {vy:.12g} 0"
        lines.append(f"X {x:.12g} {y:.12g} 0 {snap['radius'][k]:.12g} "
                     f"{int(snap['species'][k])} {int(snap['mobile'][k])} "
                     f"{int(snap['bridges'][k])} {v} {v}")
    return head + "\n".join(lines) + "\n"


def write_xyz(path: str, boundary, state, *, append: bool = False,
              replica: int | None = None, labels: dict | None = None) -> None:
    """Append (or write) one frame of ``state`` (one replica of a batch) to ``path``."""
    with open(path, "a" if append else "w") as f:
        f.write(xyz_frame(boundary, snapshot(state, replica), labels))


def read_xyz(path: str) -> list[dict]:
    """Parse the frames written by :func:`write_xyz` back (for checks and round trips)."""
    frames = []
    with open(path) as f:
        lines = f.read().splitlines()
    k = 0
    while k < len(lines):
        if not lines[k].strip():
            k += 1
            continue
        n = int(lines[k])
        comment = lines[k + 1]
        rows = [line.split() for line in lines[k + 2:k + 2 + n]]
        info = {}
        for token in _split_comment(comment):
            key, _, value = token.partition("=")
            info[key] = value.strip('"')
        frames.append({
            "info": info,
            "species": np.array([int(r[5]) for r in rows]),
            "position": np.array([[float(r[1]), float(r[2])] for r in rows]),
            "radius": np.array([float(r[4]) for r in rows]),
            "mobile": np.array([int(r[6]) for r in rows], bool),
            "bridges": np.array([int(r[7]) for r in rows]),
            "velocity": np.array([[float(r[8]), float(r[9])] for r in rows]),
        })
        k += 2 + n
    return frames


def configuration_from_xyz(path: str, frame: int = -1, top_wall: float | None = None,
                           bottom_wall: bool = False, wall: str = "soft"):
    """(particles, boundary) from frame ``frame`` of an extended XYZ file written by
    :func:`write_xyz` (positions, velocities, radii, types, mobility; the cell from ``Lattice``
    and ``pbc``: "T T F" a periodic box, "T F F" a channel, with ``top_wall`` / ``bottom_wall`` /
    ``wall`` (the top wall's kind, :class:`Channel`) as given here, since the file does not say)."""
    frames = read_xyz(path)
    if not frames:
        raise InvalidInputError(f"{path} holds no frame")
    try:
        snap = frames[frame]
    except IndexError:
        raise InvalidInputError(f"{path} has {len(frames)} frames; there is no frame {frame}") \
            from None
    lattice = [float(v) for v in snap["info"]["Lattice"].split()]
    width, height = lattice[0], lattice[4]
    pbc = snap["info"].get("pbc", "T T F").split()
    if pbc[:2] == ["T", "T"]:
        boundary = PeriodicBox(width, height)
    elif pbc[:2] == ["T", "F"]:
        boundary = Channel(width, cell_height=height, top_wall=top_wall, bottom_wall=bottom_wall,
                           wall=wall)
    else:
        raise InvalidInputError(f"{path}: pbc {snap['info'].get('pbc')!r} is neither a "
                                "periodic box (T T F) nor a channel (T F F)")
    for name in ("position", "radius", "velocity"):
        bad = np.flatnonzero(~np.all(np.isfinite(np.reshape(snap[name], (len(snap[name]), -1))),
                                     axis=1))
        if len(bad):
            raise InvalidInputError(
                f"{path}, frame {frame}: disk {int(bad[0])} (of {len(snap[name])}) has a "
                f"non-finite {name} {snap[name][bad[0]].tolist()}"
                + (f" ({len(bad)} disks in all)" if len(bad) > 1 else ""))
    particles = Particles(snap["position"], snap["radius"], snap["species"].astype(np.int32),
                          snap["mobile"], snap["velocity"])
    return particles, boundary


def _split_comment(comment: str) -> list[str]:
    out, cur, quoted = [], "", False
    for ch in comment:
        if ch == '"':
            quoted = not quoted
        if ch == " " and not quoted:
            if cur:
                out.append(cur)
            cur = ""
        else:
            cur += ch
    if cur:
        out.append(cur)
    return out


class H5MDWriter:
    """Appends frames and observables to an H5MD file (see the module docstring)."""

    def __init__(self, path: str, boundary, scene_toml: str = "", *, mode: str = "w",
                 replica_parameters: list[dict] | None = None):
        self.path = path
        self.file = h5py.File(path, mode)
        self.boundary = boundary
        self.replica_parameters = replica_parameters
        f = self.file
        if "h5md" not in f:
            h5 = f.create_group("h5md")
            h5.attrs["version"] = np.array([1, 1])
            h5.create_group("creator").attrs.update({"name": "wetjax", "version": _version()})
            h5.create_group("author").attrs["name"] = os.environ.get("USER", "unknown")
            units = h5.create_group("modules/units")
            units.attrs["version"] = np.array([1, 0])
            units.attrs["system"] = "wetjax rescaled units"
            par = f.create_group("parameters/wetjax")
            par.attrs["scene_toml"] = scene_toml
            par.attrs["units"] = UNIT_LEGEND
            f.create_group("particles")
            f.create_group("observables")

    def _series(self, group, name: str, value: np.ndarray, step: int, time: float,
                unit: str | None = None):
        if name not in group:
            g = group.create_group(name)
            g.create_dataset("step", shape=(0,), maxshape=(None,), dtype="i8")
            g.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8")
            g["time"].attrs["unit"] = TIME_UNIT
            v = g.create_dataset("value", shape=(0,) + value.shape,
                                 maxshape=(None,) + value.shape, dtype=value.dtype,
                                 chunks=(1,) + value.shape if value.size else None)
            if unit:
                v.attrs["unit"] = unit
        g = group[name]
        n = g["step"].shape[0]
        for key, item in (("step", step), ("time", time), ("value", value)):
            g[key].resize(n + 1, axis=0)
            g[key][n] = item

    def frame(self, state) -> None:
        """The particles of every replica at the state's current step."""
        batch = _replicas(state)
        step = int(np.max(np.asarray(state.step)))
        for r in range(batch or 1):
            snap = snapshot(state, r if batch else None)
            name = f"replica_{r}" if batch else "all"
            grp = self.file["particles"].require_group(name)
            if batch and self.replica_parameters and "parameters" not in grp.attrs:
                grp.attrs["parameters"] = parameter_label(self.replica_parameters[r])
            if "box" not in grp:
                box = grp.create_group("box")
                box.attrs["dimension"] = 2
                periodic = self.boundary.periodic_y
                box.attrs["boundary"] = np.array(
                    [b.encode() for b in ("periodic", "periodic" if periodic else "none")])
                box.create_dataset("edges", data=np.asarray(
                    (self.boundary.width, self.boundary.height if periodic else
                     self.boundary.cell_height), float))
            self._series(grp, "position", snap["position"], step, snap["time"], LENGTH_UNIT)
            self._series(grp, "velocity", snap["velocity"], step, snap["time"], VELOCITY_UNIT)
            self._series(grp, "bridges", snap["bridges"], step, snap["time"])
            for key in ("radius", "species", "mobile"):
                if key not in grp:
                    grp.create_dataset(key, data=np.asarray(snap[key]))
                    if key == "radius":
                        grp[key].attrs["unit"] = LENGTH_UNIT

    def observables(self, records: dict[str, Any]) -> None:
        """Append recorded observables (the records of a run: arrays with a time axis, and a
        leading replica axis for batches)."""
        time = np.asarray(records["time"])
        steps = np.asarray(records["step"])
        batched = time.ndim == 2
        for name, value in records.items():
            if name in ("time", "step"):
                continue
            value = np.asarray(value)
            for t in range(time.shape[-1]):
                v = value[:, t] if batched else value[t]
                self._series(self.file["observables"], name, np.asarray(v),
                             int(np.max(steps[..., t])), float(np.max(time[..., t])),
                             OBSERVABLE_UNITS.get(name))

    def averages(self, averages, stage: str = "") -> None:
        """Append the finished windows of an :class:`~wetjax.sim.averaging.Averages`: for every
        quantity ``q`` the series ``average_q`` (window means) and ``average_q_error``
        (standard errors from the block averages), and ``average_q_std`` for directly averaged
        quantities; time and step are the window ends. Attributes say the window, blocks, sample
        interval, the stage, profile bin centres and histogram edges."""
        if averages is None or not averages.windows:
            return
        steps = np.asarray(averages.step_end)
        time = np.asarray(averages.time_end)
        batched = averages.batched
        obs = self.file["observables"]
        for name in averages.mean:
            unit = OBSERVABLE_UNITS.get(name)
            for kind, store in (("", averages.mean), ("_error", averages.error),
                                ("_std", averages.std)):
                if name not in store:
                    continue
                series = f"average_{name}{kind}"
                value = np.asarray(store[name], float)
                for t in range(steps.shape[-1]):
                    v = value[:, t] if batched else value[t]
                    self._series(obs, series, v, int(np.max(steps[..., t])),
                                 float(np.max(time[..., t])), unit)
                g = obs[series]
                g.attrs.update({"window_steps": averages.average.window,
                                "blocks": averages.average.blocks,
                                "sample_every": averages.average.sample_every})
                if stage:
                    g.attrs["stages"] = " | ".join(sorted(
                        set(str(g.attrs.get("stages", "")).split(" | ")) - {""} | {stage}))
                if averages.centers is not None and name.startswith("profile_"):
                    g.attrs["bin_centers"] = np.asarray(averages.centers, float)
                    g.attrs["bin_axis"] = "xy"[averages.average.bins.axis]
                if name in averages.edges and averages.edges[name] is not None:
                    g.attrs["edges"] = np.asarray(averages.edges[name], float)

    def counts(self) -> dict:
        """Number of stored frames and observable rows (saved in checkpoints for resume)."""
        return {path: int(grp["step"].shape[0]) for path, grp in self._all_series()}

    def truncate(self, counts: dict) -> None:
        """Cut every series back to the lengths in ``counts`` (resume after a crash); series
        that did not exist at the checkpoint are removed."""
        for path, grp in list(self._all_series()):
            n = counts.get(path)
            if n is None:
                del self.file[path]
                continue
            for key in ("step", "time", "value"):
                grp[key].resize(n, axis=0)

    def _all_series(self):
        """(path, group) of every step/time/value series: /observables/<name> and
        /particles/<group>/<name>."""
        for name, grp in self.file["observables"].items():
            yield f"observables/{name}", grp
        for name, grp in self.file["particles"].items():
            for sub, item in grp.items():
                if hasattr(item, "keys") and "step" in item:
                    yield f"particles/{name}/{sub}", item

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def read_h5md(path: str, replica: int | None = None) -> tuple[list[dict], dict]:
    """(frames, observables) of an H5MD file written by :class:`H5MDWriter`.

    frames: one dict per stored frame of particle group ``all`` (``replica`` None) or
    ``replica_<k>``, with position, velocity, bridges (per disk), time, radius and mobile.
    observables: name -> value array (frames first, then replicas for a batch), plus ``time``.
    """
    group = "all" if replica is None else f"replica_{replica}"
    with h5py.File(path, "r") as f:
        frames = []
        if group in f["particles"]:
            parts = f["particles"][group]
            for k in range(parts["position/value"].shape[0]):
                frames.append({"position": parts["position/value"][k],
                               "velocity": parts["velocity/value"][k],
                               "bridges": parts["bridges/value"][k],
                               "time": float(parts["position/time"][k]),
                               "radius": parts["radius"][()], "mobile": parts["mobile"][()]})
        records = {name: f["observables"][name]["value"][()] for name in f["observables"]}
        if records:
            records["time"] = next(iter(f["observables"].values()))["time"][()]
    return frames, records


def read_averages(path: str) -> dict:
    """The window averages of an H5MD file: {quantity: {"time", "step", "mean", "error"[,
    "std"], and the attributes (bin_centers, edges, window_steps, ...)}}."""
    out = {}
    with h5py.File(path, "r") as f:
        obs = f["observables"]
        for series in obs:
            if not series.startswith("average_") or series.endswith(("_error", "_std")):
                continue
            name = series[len("average_"):]
            g = obs[series]
            entry = {"time": g["time"][()], "step": g["step"][()], "mean": g["value"][()],
                     **{k: g.attrs[k] for k in g.attrs}}
            for kind in ("error", "std"):
                if f"{series}_{kind}" in obs:
                    entry[kind] = obs[f"{series}_{kind}"]["value"][()]
            out[name] = entry
    return out


def _version() -> str:
    try:
        return version("wetjax")
    except Exception:  # noqa: BLE001 - not installed as a distribution
        return "unknown"
