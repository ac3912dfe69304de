"""Scene files: a whole job (geometry, force laws, parameters, protocol stages, what to record,
outputs, an optional sweep) as a TOML file or the equivalent Python dict.

Layout (every table but ``[geometry]`` and ``[[stages]]`` is optional)::

    [scene]            name, description, integrator ("gear5"|"verlet"),
                       dtype ("float64"|"float32"|"mixed")
    [geometry]         builder = "regular_pile" | "random_box" | "sedimented_pile" |
                       "isochoric_packing" (Table 4.1: area_fraction, width, seed) |
                       "dense_packing" | "from_xyz" (a frame of an extended XYZ file: path,
                       frame, top_wall, bottom_wall, wall), plus that builder's keyword arguments;
                       max_overlap = the largest start overlap over the smaller radius (0.5;
                       "any" for a soft start)
    [forces]           repulsion, bridges ("minimal", "minimal_smooth", "soulie" or "none"),
                       drag, damping (booleans), body_forces (list of names)
    [parameters]       any wetjax.Params field (thesis units; ``tilt`` in radians, or
                       ``tilt_deg`` in degrees)
    [[stages]]         name, duration (simulation time), parameters = {overrides}; run in order,
                       each stage starting from the previous stage's parameters (Table 2.1 is
                       four stages)
    [record]           observables = [...], every = steps between records
    [output]           h5md (bool), xyz_every (steps, 0: last frame only), checkpoint_every
                       (steps, 0: none), movie (bool)
    [sweep]            Params fields (not dt) or ``seed`` mapped to lists: the cartesian product
                       runs as one batched program; a swept field takes its swept value until
                       the first stage that sets it (overrides accumulate), so a sweep of a
                       field the first stage sets is refused

:func:`load`/:func:`loads` parse and validate (errors name the key and the reason);
:func:`dumps` writes a spec back (TOML -> spec -> TOML round-trips).
"""

from __future__ import annotations

import inspect
import itertools
import math
import tomllib
from dataclasses import dataclass, field
from typing import Any

import tomli_w

from ..errors import InvalidInputError
from ..io import outputs
from ..model import forces, integrators
from ..model.parameters import Params, validate_params
from ..model.particles import MAX_START_OVERLAP
from ..model.scene import Scene, check_dtype
from ..sim.recording import Record
from ..studies import configurations, protocols
from .schema import (  # noqa: F401 -- the scene file's shape, re-exported
    FORCE_KEYS,
    OUTPUT_KEYS,
    SCENE_KEYS,
    TABLES,
    SceneFileError,
)
from .schema import check_table as _check_table
from .schema import check_types as _check_types

BUILDERS = {
    "regular_pile": configurations.regular_pile,
    "random_box": configurations.random_box,
    "sedimented_pile": protocols.sedimented_pile,
    "dense_packing": protocols.dense_packing,
    "isochoric_packing": protocols.isochoric_packing,
    "from_xyz": outputs.configuration_from_xyz,
}
@dataclass(frozen=True)
class Stage:
    """One protocol stage: run ``duration`` time units with ``parameters`` overriding the
    parameters of the stage before."""

    name: str
    duration: float
    parameters: dict = field(default_factory=dict)
    # a plateau of a ramp stage: the ramp's table ({name, parameter, start, stop, step, dwell,
    # parameters}) and the plateau's index; plain stages have None and -1
    ramp: dict | None = None
    plateau: int = -1

    @property
    def source(self) -> str:
        """The name of the scene file's stage this stage comes from (a ramp's name for its
        plateaus)."""
        return self.ramp["name"] if self.ramp else self.name

    def sets(self, key: str) -> bool:
        """Whether this stage overrides the parameter ``key`` (``tilt_deg`` and ``tilt`` are one
        parameter)."""
        names = {"tilt", "tilt_deg"} if key in ("tilt", "tilt_deg") else {key}
        return bool(names & self.parameters.keys())


@dataclass(frozen=True)
class SceneSpec:
    """A validated scene file. ``scene()``, ``build()`` and ``params()`` turn it into the
    objects of the Python API."""

    name: str
    geometry: dict
    forces: dict
    parameters: dict
    stages: tuple[Stage, ...]
    description: str = ""
    integrator: str = "gear5"
    dtype: str = "float64"
    record: tuple[str, ...] = ()
    record_every: int = 0
    record_profile_axis: int = 1
    output: dict = field(default_factory=dict)
    sweep: dict = field(default_factory=dict)
    average: dict = field(default_factory=dict)

    def build(self, seed: int | None = None):
        """(particles, boundary) from the geometry builder (``seed`` overrides the file's)."""
        kwargs = {k: v for k, v in self.geometry.items() if k not in ("builder", "max_overlap")}
        if seed is not None:
            kwargs["seed"] = seed
        return BUILDERS[self.geometry["builder"]](**kwargs)

    @property
    def max_overlap(self) -> float | None:
        """The largest start overlap allowed, over the smaller radius ([geometry] max_overlap;
        "any": None, a soft start)."""
        value = self.geometry.get("max_overlap", MAX_START_OVERLAP)
        return None if value == "any" else float(value)

    def scene(self, boundary) -> Scene:
        """The physics of this file on ``boundary`` (what the geometry builder made)."""
        bridges = self.forces.get("bridges", "none")
        return Scene(boundary, repulsion=self.forces.get("repulsion", "nonlinear_spring"),
                     bridges=None if bridges == "none" else bridges,
                     drag=self.forces.get("drag", False),
                     damping=self.forces.get("damping", False),
                     body_forces=tuple(self.forces.get("body_forces", ())),
                     integrator=self.integrator, dtype=self.dtype)

    def recording(self) -> Record:
        """What the file's ``[record]`` table asks for."""
        return Record(self.record, self.record_every or None, self.record_profile_axis)

    def params(self) -> Params:
        return Params(**_params_fields(self.parameters))

    def averaging(self):
        """(the file's :class:`~wetjax.sim.averaging.Average`, the names of the stages it
        averages), or (None, ()) without an ``[average]`` table."""
        if not self.average:
            return None, ()
        return build_average(self.average), tuple(self.averaged_stages())

    def averaged_stages(self) -> list[str]:
        if not self.average:
            return []
        return list(self.average.get("stages", [self.stages[-1].source]))

    def stage_params(self) -> list[Params]:
        """The parameters in force during each stage (overrides accumulate)."""
        current = dict(_params_fields(self.parameters))
        out = []
        for stage in self.stages:
            current.update(_params_fields(stage.parameters))
            out.append(Params(**current))
        return out

    def sweep_points(self) -> list[dict]:
        """The cartesian product of the sweep lists, one dict per replica ([{}] if none)."""
        if not self.sweep:
            return [{}]
        keys = list(self.sweep)
        return [dict(zip(keys, combo, strict=True))
                for combo in itertools.product(*(self.sweep[k] for k in keys))]

    def to_dict(self) -> dict:
        out: dict[str, Any] = {"scene": {"name": self.name, "integrator": self.integrator,
                                         "dtype": self.dtype}}
        if self.description:
            out["scene"]["description"] = self.description
        out["geometry"] = dict(self.geometry)
        out["forces"] = dict(self.forces)
        out["parameters"] = dict(self.parameters)
        out["stages"] = []
        for s in self.stages:
            if s.ramp is None:
                out["stages"].append({"name": s.name, "duration": s.duration,
                                      **({"parameters": dict(s.parameters)} if s.parameters
                                         else {})})
            elif s.plateau == 0:  # a ramp is written once, as the file had it
                r = dict(s.ramp)
                table = {"name": r.pop("name"), "dwell": r.pop("dwell"),
                         "ramp": {k: r[k] for k in ("parameter", "start", "stop", "step")}}
                if r.get("parameters"):
                    table["parameters"] = dict(r["parameters"])
                out["stages"].append(table)
        if self.average:
            out["average"] = dict(self.average)
        if self.record:
            out["record"] = {"observables": list(self.record), "every": self.record_every,
                             "profile_axis": self.record_profile_axis}
        if self.output:
            out["output"] = dict(self.output)
        if self.sweep:
            out["sweep"] = {k: list(v) for k, v in self.sweep.items()}
        return out


def _params_fields(values: dict) -> dict:
    out = {k: v for k, v in values.items() if k != "tilt_deg"}
    if "tilt_deg" in values:
        out["tilt"] = math.radians(values["tilt_deg"])
    return out


def _speak(key: str, check, *args):
    """``check(*args)``, its :class:`InvalidInputError` re-raised naming the file's ``key``: the
    objects of the Python API validate, the scene file only says where."""
    try:
        return check(*args)
    except SceneFileError:
        raise
    except InvalidInputError as err:
        raise SceneFileError(key, str(err)) from None


def _check_parameters(values: dict, prefix: str) -> None:
    if not isinstance(values, dict):
        raise SceneFileError(prefix, "must be a table of parameter values")
    allowed = set(Params._fields) | {"tilt_deg"}
    for key, value in values.items():
        where = f"{prefix}.{key}"
        if key not in allowed:
            raise SceneFileError(where, f"unknown parameter; allowed: {sorted(allowed)}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SceneFileError(where, f"must be a number, got {value!r}")
        _speak(where, validate_params, Params(**_params_fields({key: value})))
    if "tilt" in values and "tilt_deg" in values:
        raise SceneFileError(f"{prefix}.tilt_deg", "give tilt (radians) or tilt_deg, not both")


def from_dict(data: dict) -> SceneSpec:
    """Validate a scene-file dict (as read from TOML) and build the spec: each table checked
    by its own function below, every error naming the key."""
    if not isinstance(data, dict):
        raise SceneFileError("<file>", "a scene file is a TOML table")
    for key in data:
        if key not in TABLES:
            raise SceneFileError(key, f"unknown table; allowed: {list(TABLES)}")
    meta = _checked_meta(data)
    geometry, accepted = _checked_geometry(data)
    force_table = _checked_forces(data)
    bridges = force_table.get("bridges", "none")
    parameters = _check_table(data, "parameters")
    _check_parameters(parameters, "parameters")
    stages = _checked_stages(data)
    record, every, profile_axis = _checked_record(data, bridges != "none")
    output = _check_table(data, "output")
    _check_types(output, OUTPUT_KEYS, "output")
    for key in ("xyz_every", "checkpoint_every"):
        if output.get(key, 0) < 0:
            raise SceneFileError(f"output.{key}", "must be >= 0 steps")
    sweep = _check_table(data, "sweep")
    for key, values in sweep.items():
        _check_sweep(key, values, stages, geometry["builder"], accepted)
    average = _checked_average(data, stages, every)
    return SceneSpec(name=meta.get("name", "unnamed"), description=meta.get("description", ""),
                     integrator=meta.get("integrator", "gear5"),
                     dtype=meta.get("dtype", "float64"), geometry=dict(geometry),
                     forces=dict(force_table), parameters=dict(parameters),
                     stages=tuple(stages), record=record, record_every=int(every),
                     record_profile_axis=int(profile_axis),
                     output=dict(output), sweep={k: list(v) for k, v in sweep.items()},
                     average=dict(average))


def _checked_meta(data: dict) -> dict:
    """The [scene] table: name, description, a known integrator and dtype."""
    meta = _check_table(data, "scene")
    _check_types(meta, SCENE_KEYS, "scene")
    _speak("scene.integrator", integrators.integrator, meta.get("integrator", "gear5"))
    _speak("scene.dtype", check_dtype, meta.get("dtype", "float64"))
    return meta


def _checked_geometry(data: dict) -> tuple[dict, dict]:
    """The [geometry] table and its builder's parameters: a known builder, only its
    arguments, all its required ones, a valid max_overlap."""
    if "geometry" not in data:
        raise SceneFileError("geometry", "missing: a scene file must say how to build the disks")
    geometry = _check_table(data, "geometry")
    builder = geometry.get("builder")
    if builder not in BUILDERS:
        raise SceneFileError("geometry.builder", f"unknown {builder!r}; choose {sorted(BUILDERS)}")
    accepted = inspect.signature(BUILDERS[builder]).parameters
    if "max_overlap" in geometry:
        value = geometry["max_overlap"]
        if value != "any" and not (isinstance(value, int | float) and not isinstance(value, bool)
                                   and value >= 0):
            raise SceneFileError("geometry.max_overlap", f"must be a number >= 0 (the largest "
                                 f"start overlap over the smaller radius) or \"any\", got "
                                 f"{value!r}")
    for key in geometry:
        if key not in ("builder", "max_overlap") and key not in accepted:
            raise SceneFileError(f"geometry.{key}",
                                 f"not an argument of {builder}; allowed: {list(accepted)}")
    required = [n for n, p in accepted.items()
                if p.default is inspect.Parameter.empty and p.kind is not p.VAR_KEYWORD]
    for key in required:
        if key not in geometry:
            raise SceneFileError(f"geometry.{key}", f"missing (required by {builder})")
    return geometry, accepted


def _checked_forces(data: dict) -> dict:
    """The [forces] table: known repulsion, bridge and body-force laws."""
    force_table = _check_table(data, "forces")
    _check_types(force_table, FORCE_KEYS, "forces")
    _speak("forces.repulsion", forces.repulsion_law,
           force_table.get("repulsion", "nonlinear_spring"))
    bridges = force_table.get("bridges", "none")
    if bridges != "none":
        _speak("forces.bridges", forces.bridge_law, bridges)
    for name in force_table.get("body_forces", []):
        _speak("forces.body_forces", forces.body_force, name)
    return force_table


def _checked_stages(data: dict) -> list[Stage]:
    """The [[stages]]: each a duration with parameter overrides, or a ramp's plateaus."""
    raw_stages = data.get("stages")
    if not raw_stages:
        raise SceneFileError("stages", "missing: give at least one [[stages]] with a duration")
    if not isinstance(raw_stages, list):
        raise SceneFileError("stages", "must be an array of tables ([[stages]])")
    stages = []
    for k, st in enumerate(raw_stages):
        where = f"stages[{k}]"
        if not isinstance(st, dict):
            raise SceneFileError(where, "must be a table")
        if "ramp" in st:
            stages.extend(_ramp_stages(st, k))
            continue
        for key in st:
            if key not in ("name", "duration", "parameters"):
                raise SceneFileError(f"{where}.{key}", "unknown key; allowed: ['name', "
                                     "'duration', 'parameters'] (or 'ramp' and 'dwell')")
        duration = _positive_time(st.get("duration"), f"{where}.duration")
        overrides = st.get("parameters", {})
        _check_parameters(overrides, f"{where}.parameters")
        stages.append(Stage(str(st.get("name", f"stage {k}")), duration, dict(overrides)))
    names = [st.source for st in stages if st.plateau <= 0]  # one per stage of the file
    if len(set(names)) != len(names):
        raise SceneFileError("stages", "stage names must be unique (the [average] table and "
                             "the outputs refer to stages by name)")
    return stages


def _checked_record(data: dict, wet: bool) -> tuple[tuple, int, int]:
    """(observables, every, profile_axis) of the [record] table, checked against the scene's
    wetness."""
    record_table = _check_table(data, "record")
    _check_types(record_table, {"observables": list, "every": int, "profile_axis": int},
                 "record")
    profile_axis = record_table.get("profile_axis", 1)
    if profile_axis not in (0, 1):
        raise SceneFileError("record.profile_axis", "must be 0 (bins along x, the cosine-driven "
                             "box) or 1 (along y, piles and channels)")
    record = tuple(record_table.get("observables", ()))
    recording = _speak("record.observables", Record, record)
    _speak("record.observables", recording.check_wet, wet)
    every = record_table.get("every", 0)
    if record and every <= 0:
        raise SceneFileError("record.every", "must be a number of steps > 0 when recording")
    if every:
        _speak("record.every", Record, record, every)
    return record, every, profile_axis


def _check_sweep(key: str, values, stages: list[Stage], builder: str, accepted) -> None:
    """One ``[sweep]`` entry: a Params field (not dt, not one the first stage sets) or the
    builder's seed, with a non-empty list of valid values."""
    where = f"sweep.{key}"
    if key != "seed" and key not in Params._fields and key != "tilt_deg":
        raise SceneFileError(where, "unknown parameter; sweep Params fields or seed")
    if key == "seed" and "seed" not in accepted:
        raise SceneFileError(where, f"the {builder} builder takes no seed")
    if not isinstance(values, list) or not values:
        raise SceneFileError(where, "must be a non-empty list")
    if key == "seed":
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            raise SceneFileError(where, "seeds must be integers")
    else:
        for v in values:
            _check_parameters({key: v}, "sweep")  # names sweep.<key>
    if key == "dt":
        # one batched program runs the same number of steps for every replica, so a swept
        # dt would end its replicas at different times
        raise SceneFileError(where, "dt cannot be swept: the replicas of one batch take the "
                             "same steps; run one job per dt")
    if key != "seed" and stages and stages[0].sets(key):
        # stage overrides accumulate: from the first stage that sets a field on, every stage
        # runs with the set value, so this sweep would change nothing
        raise SceneFileError(where, f"the first stage ({stages[0].name}) sets {key} "
                             "itself, and later stages inherit it, so the sweep would change "
                             "nothing; remove it from that stage or sweep another field")


def _checked_average(data: dict, stages: list[Stage], every: int) -> dict:
    """The [average] table: buildable, naming existing stages, sampling every divisor of
    record.every."""
    names = [st.source for st in stages if st.plateau <= 0]
    average = _check_table(data, "average")
    if average:
        _speak("average", build_average, average)
        for name in average.get("stages", []):
            if name not in names:
                raise SceneFileError("average.stages", f"no stage named {name!r}; stages: "
                                     f"{sorted(set(names))}")
        se = average.get("sample_every", 10)
        if int(every) and int(every) % se:
            raise SceneFileError("record.every", f"must be a multiple of average.sample_every "
                                 f"({se}) when averaging")
    return average


def _positive_time(value, key: str, per: str = "") -> float:
    """A stage's duration or a ramp's dwell: a finite time > 0."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and value > 0):
        raise SceneFileError(key, f"must be a time > 0{per}, got {value!r}")
    return float(value)


RAMP_KEYS = ("parameter", "start", "stop", "step")


def _ramp_stages(st: dict, k: int) -> list[Stage]:
    """The plateaus of a ramp stage ``{name, ramp = {parameter, start, stop, step}, dwell,
    parameters}``: one stage of ``dwell`` time units per value, each checked as a parameter."""
    from ..studies.ramps import ramp_field, ramp_values

    where = f"stages[{k}]"
    for key in st:
        if key not in ("name", "ramp", "dwell", "parameters"):
            raise SceneFileError(f"{where}.{key}", "unknown key of a ramp stage; allowed: "
                                 "['name', 'ramp', 'dwell', 'parameters']")
    ramp = st["ramp"]
    if not isinstance(ramp, dict):
        raise SceneFileError(f"{where}.ramp", "must be a table {parameter, start, stop, step}")
    for key in ramp:
        if key not in RAMP_KEYS:
            raise SceneFileError(f"{where}.ramp.{key}", f"unknown key; allowed: {list(RAMP_KEYS)}")
    for key in RAMP_KEYS:
        if key not in ramp:
            raise SceneFileError(f"{where}.ramp.{key}", "missing")
    name = ramp["parameter"]
    _speak(f"{where}.ramp.parameter", ramp_field, name)
    values = _speak(f"{where}.ramp", ramp_values, ramp["start"], ramp["stop"], ramp["step"])
    dwell = _positive_time(st.get("dwell"), f"{where}.dwell", " per plateau")
    overrides = st.get("parameters", {})
    _check_parameters(overrides, f"{where}.parameters")
    if Stage("", dwell, overrides).sets(name):
        raise SceneFileError(f"{where}.parameters.{name}", "is the ramped parameter")
    title = str(st.get("name", f"stage {k}"))
    table = {"name": title, "parameter": name, "start": ramp["start"], "stop": ramp["stop"],
             "step": ramp["step"], "dwell": dwell, "parameters": dict(overrides)}
    out = []
    for j, v in enumerate(values):
        value = float(v)
        _check_parameters({name: value}, f"{where}.ramp (plateau {j}: {name} = {value:g})")
        out.append(Stage(f"{title} [{name}={value:.6g}]", dwell,
                         {**overrides, name: value}, table, j))
    return out


def _construct(key: str, cls, kwargs: dict):
    """``cls(**kwargs)`` for a table of the file: unknown keys and invalid values named."""
    import dataclasses

    allowed = [f.name for f in dataclasses.fields(cls)]
    for k in kwargs:
        if k not in allowed:
            raise SceneFileError(f"{key}.{k}", f"unknown key; allowed: {allowed}")
    return _speak(key, lambda: cls(**kwargs))


def build_average(table: dict):
    """The :class:`~wetjax.sim.averaging.Average` of an ``[average]`` table: quantities,
    sample_every, window (steps), blocks, bins = {axis, width, origin, extent, subtract_drift},
    histograms = [{quantity, bins, range, max_count}], autocorrelation = {quantity, max_lag},
    stages (names; default the last stage)."""
    from ..sim import averaging

    allowed = {"quantities", "sample_every", "window", "blocks", "bins", "histograms",
               "autocorrelation", "stages"}
    for key in table:
        if key not in allowed:
            raise SceneFileError(f"average.{key}", f"unknown key; allowed: {sorted(allowed)}")
    if not isinstance(table.get("bins", {}), dict):
        raise SceneFileError("average.bins", "must be a table {axis, width, origin, extent, "
                             "subtract_drift}")
    bins = _construct("average.bins", averaging.Bins, table.get("bins", {}))
    hists = []
    for j, h in enumerate(table.get("histograms", [])):
        if not isinstance(h, dict):
            raise SceneFileError(f"average.histograms[{j}]", "must be a table")
        h = dict(h)
        if "range" in h:
            h["range"] = tuple(h["range"])
        hists.append(_construct(f"average.histograms[{j}]", averaging.Histogram, h))
    auto = table.get("autocorrelation")
    if auto is not None:
        if not isinstance(auto, dict):
            raise SceneFileError("average.autocorrelation", "must be a table {quantity, max_lag}")
        auto = _construct("average.autocorrelation", averaging.Autocorrelation, auto)
    stages = table.get("stages", [])
    if not isinstance(stages, list) or not all(isinstance(x, str) for x in stages):
        raise SceneFileError("average.stages", "must be a list of stage names")
    return _speak("average", lambda: averaging.Average(
        tuple(table.get("quantities", ())), table.get("sample_every", 10),
        table.get("window", 10_000), table.get("blocks", 10), bins, tuple(hists), auto))


def loads(text: str) -> SceneSpec:
    """Parse a scene file from TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneFileError("<toml>", f"not valid TOML: {err}") from None
    return from_dict(data)


def load(path: str) -> SceneSpec:
    """Parse the scene file at ``path``."""
    with open(path, encoding="utf-8") as f:
        return loads(f.read())


def dumps(spec: SceneSpec) -> str:
    """The spec as TOML text (``loads(dumps(spec)) == spec``)."""
    return tomli_w.dumps(spec.to_dict())
