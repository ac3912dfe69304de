"""The scene file's shape, checkable without the engine: its tables, the keys and types of the
simple tables, the builder's name and the parameter names. :func:`precheck` runs these on a file
before JAX is imported, so the command line reports a missing file, broken TOML or an unknown
key in well under a second; :mod:`wetjax.jobs.scenefile` then makes every check (it needs the
force laws, the builders and the observables, which import JAX)."""

from __future__ import annotations

import os
import tomllib

from ..errors import InvalidInputError
from ..model.parameters import Params


class SceneFileError(InvalidInputError):
    """An invalid scene file: the message starts with the offending key."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"{key}: {reason}")
        self.key = key


TABLES = ("scene", "geometry", "forces", "parameters", "stages", "record", "output", "sweep",
          "average")
SCENE_KEYS = {"name": str, "description": str, "integrator": str, "dtype": str}
FORCE_KEYS = {"repulsion": str, "bridges": str, "drag": bool, "damping": bool,
              "body_forces": list}
OUTPUT_KEYS = {"h5md": bool, "xyz_every": int, "checkpoint_every": int, "movie": bool}
BUILDER_NAMES = ("regular_pile", "random_box", "sedimented_pile", "dense_packing",
                 "isochoric_packing", "from_xyz")
"""The geometry builders (:data:`wetjax.jobs.scenefile.BUILDERS` maps them to functions)."""


def check_table(data: dict, key: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise SceneFileError(key, f"must be a table, got {type(value).__name__}")
    return value


def check_types(table: dict, schema: dict, prefix: str) -> None:
    for key, value in table.items():
        if key not in schema:
            raise SceneFileError(f"{prefix}.{key}", f"unknown key; allowed: {sorted(schema)}")
        want = schema[key]
        if want is int and isinstance(value, bool) or not isinstance(value, want):
            raise SceneFileError(f"{prefix}.{key}",
                                 f"must be {want.__name__}, got {type(value).__name__}")


def parameter_names() -> set[str]:
    return set(Params._fields) | {"tilt_deg"}


def read(path: str) -> dict:
    """The TOML of the scene file at ``path`` (a missing file or broken TOML: one clear error)."""
    if not os.path.isfile(path):
        raise InvalidInputError(f"no scene file {path!r}")
    with open(path, "rb") as f:
        try:
            return tomllib.load(f)
        except tomllib.TOMLDecodeError as err:
            raise SceneFileError("<toml>", f"not valid TOML: {err}") from None


def precheck(data: dict) -> None:
    """The checks of a scene-file dict that need no engine (tables, simple keys and types, the
    builder's name, parameter names in [parameters] and in the stages)."""
    if not isinstance(data, dict):
        raise SceneFileError("<file>", "a scene file is a TOML table")
    for key in data:
        if key not in TABLES:
            raise SceneFileError(key, f"unknown table; allowed: {list(TABLES)}")
    check_types(check_table(data, "scene"), SCENE_KEYS, "scene")
    if "geometry" not in data:
        raise SceneFileError("geometry", "missing: a scene file must say how to build the disks")
    builder = check_table(data, "geometry").get("builder")
    if builder not in BUILDER_NAMES:
        raise SceneFileError("geometry.builder",
                             f"unknown {builder!r}; choose {sorted(BUILDER_NAMES)}")
    check_types(check_table(data, "forces"), FORCE_KEYS, "forces")
    check_types(check_table(data, "output"), OUTPUT_KEYS, "output")
    allowed = parameter_names()
    tables = [("parameters", check_table(data, "parameters"))]
    stages = data.get("stages", [])
    if isinstance(stages, list):
        tables += [(f"stages[{k}].parameters", s.get("parameters", {}))
                   for k, s in enumerate(stages) if isinstance(s, dict)]
    for prefix, table in tables:
        if isinstance(table, dict):
            for key in table:
                if key not in allowed:
                    raise SceneFileError(f"{prefix}.{key}",
                                         f"unknown parameter; allowed: {sorted(allowed)}")
