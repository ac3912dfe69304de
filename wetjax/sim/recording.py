"""What a run records, passed beside the scene (like diffrax's ``SaveAt`` beside the problem).

A :class:`Record` names observables of :mod:`wetjax.sim.observables` and how often they are
evaluated on the device; the scene stays physics only, so changing what is recorded never
changes the physics description. :func:`concat` is the one place records of several chunks are
joined (runs, jobs, replica workers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInputError
from ..model.scene import Scene
from . import observables


@dataclass(frozen=True)
class Record:
    """Observables recorded during a run.

    Attributes:
      observables: names from ``wetjax.sim.observables.OBSERVABLES`` (a single name is accepted).
      every: steps between records; None records once at the end of every chunk.
      profile_axis: the axis profiles are binned along (0: x, 1: y), bins of one mean diameter.
      functions: quantities of the user's own, recorded under their names: a
        :class:`wetjax.Observable`, a function ``fn(scene, state, params) -> array`` (named by
        its ``__name__``), a tuple of these or a dict name -> function.

    Every record also holds ``time`` and ``step``.
    """

    observables: tuple[str, ...] = ()
    every: int | None = None
    profile_axis: int = 1
    functions: tuple = ()

    def __post_init__(self):
        names = self.observables
        names = (names,) if isinstance(names, str) else tuple(names)
        unknown = [n for n in names if n not in observables.OBSERVABLES]
        if unknown:
            raise InvalidInputError(f"unknown observable(s) {unknown}; choose from "
                                    f"{sorted(observables.OBSERVABLES)}")
        object.__setattr__(self, "observables", names)
        object.__setattr__(self, "functions", observables.user_observables(
            self.functions, set(observables.OBSERVABLES) | {"time", "step"}, "Record"))
        every = self.every
        if every is not None:
            if isinstance(every, bool) or not isinstance(every, int | np.integer) or every <= 0:
                raise InvalidInputError(f"Record.every must be a number of steps > 0, got "
                                        f"{every!r}")
            object.__setattr__(self, "every", int(every))
        if self.profile_axis not in (0, 1):
            raise InvalidInputError("profile_axis must be 0 (bins along x) or 1 (along y)")

    def check(self, scene: Scene) -> None:
        """Raise if an observable needs what the scene lacks (bridges)."""
        self.check_wet(scene.wet)

    def check_wet(self, wet: bool) -> None:
        """Raise if an observable needs bridges and ``wet`` is False."""
        dry_bad = [n for n in self.observables if n in observables.WET_ONLY and not wet]
        dry_bad += [o.name for o in self.functions if o.wet_only and not wet]
        if dry_bad:
            raise InvalidInputError(f"observable(s) {dry_bad} need a wet scene (bridges is None)")


NOTHING = Record()


def observe(scene: Scene, record: Record, state, params) -> dict:
    """One record: time, step and every observable of ``record`` at ``state`` (on the device)."""
    out = {"time": state.time, "step": state.step}
    for name in record.observables:
        fn = observables.OBSERVABLES[name]
        if name in observables.PROFILES:
            out[name] = fn(scene, state, params, axis=record.profile_axis)
        else:
            out[name] = fn(scene, state, params)
    for user in record.functions:
        out[user.name] = user.fn(scene, state, params)
    return out


def concat(records: list[dict], batched: bool) -> dict:
    """Records of consecutive chunks joined along their record axis (axis 1 for a batch)."""
    if not records:
        return {}
    axis = 1 if batched else 0
    return {k: np.concatenate([np.asarray(r[k]) for r in records], axis=axis) for k in records[0]}


def up_to(records: dict, start: int, every: int, batched: bool) -> dict:
    """The real records of a chunk that started at step ``start`` and went bad: record j was due
    at step ``start + (j + 1) every``; once a replica froze at its last good state its later
    records repeat that state under its step, and are dropped (for a batch, a record is kept
    only if it is real for every replica)."""
    steps = np.asarray(records["step"])
    due = start + every * (np.arange(steps.shape[-1]) + 1)
    keep = steps == due
    keep_all = keep.all(axis=0) if batched else keep
    axis = 1 if batched else 0
    return {k: np.compress(keep_all, v, axis=axis) for k, v in records.items()}
