"""Ramps of a control parameter with a dwell at each value (the hysteresis loops of chapters 3
and 4: F0 stepped by 2e-4 every 1e3 time units in Fig. 4.24, the tilt in Fig. 3.10).

:func:`ramp` runs plateau after plateau from the previous plateau's final state, averages each
plateau with an :class:`~wetjax.sim.averaging.Average`, classifies its last window
(:func:`wetjax.studies.steady.phase`) and tests it for drift; the transition is where the
classification flips. A batched state runs several seeds and several ramps (a 2-D ``values``
array, one column per replica) as one vmapped program.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ..errors import InvalidInputError
from ..model.parameters import Params, validate_params
from ..model.scene import Scene
from ..sim.averaging import Average, Averages
from . import steady as steady_mod


def _runner():
    from ..sim import runner  # the step's modules, loaded when a ramp runs

    return runner


def ramp_values(start: float, stop: float, step: float) -> np.ndarray:
    """The plateau values start, start + step, ... up to stop (inclusive within 1e-9 step); a
    zero step, or one that points away from ``stop``, is refused."""
    for name, v in (("start", start), ("stop", stop), ("step", step)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise InvalidInputError(f"ramp {name} must be a finite number, got {v!r}")
    if step == 0:
        raise InvalidInputError("a ramp needs a step != 0")
    # a stop within 1e-9 step of the start on the wrong side is the start (round-off of a
    # start computed as solid + step, say): one plateau, as the inclusive rule gives
    if (stop - start) * step < 0 and abs(stop - start) > 1e-9 * abs(step):
        raise InvalidInputError(f"a ramp from {start:g} to {stop:g} needs a step of the sign of "
                                f"{stop - start:g}, got {step:g}")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    return start + step * np.arange(n)


def ramp_field(field: str) -> str:
    """The ``Params`` field a ramp of ``field`` steps (``tilt_deg``: ``tilt``); refuses ``dt``
    (a plateau's length is a number of steps) and names that are not parameters."""
    if field == "dt":
        raise InvalidInputError("dt cannot be ramped: a plateau's length is a number of steps")
    name = "tilt" if field == "tilt_deg" else field
    if name not in Params._fields:
        raise InvalidInputError(f"ramp: {field!r} is not a Params field; choose from "
                                f"{[f for f in Params._fields if f != 'dt']} or tilt_deg")
    return name


def ramp_parameters(params: Params, field: str, values) -> list[Params]:
    """The parameters of every plateau (``values``: 1-D, or 2-D (plateaus, replicas)); each
    checked by ``validate_params`` under the ramp's name. ``tilt_deg`` ramps the tilt in
    degrees."""
    name = ramp_field(field)
    values = np.asarray(values, float)
    if values.ndim not in (1, 2) or values.shape[0] < 1:
        raise InvalidInputError("ramp values must be 1-D (plateaus) or 2-D (plateaus, replicas)")
    out = []
    for k, v in enumerate(values):
        v = np.radians(v) if field == "tilt_deg" else v
        p = params.replace(**{name: float(v) if np.ndim(v) == 0 else v})
        try:
            validate_params(p)
        except InvalidInputError as err:
            raise InvalidInputError(f"ramp of {field}, plateau {k} ({values[k]}): {err}") from None
        out.append(p)
    return out


class RampResult(NamedTuple):
    """One entry per plateau: ``values`` (plateaus[, replicas]), ``fluid`` (the last window's
    phase), ``steady`` (no drift over the plateau's windows; None where it had fewer than 3),
    ``averages`` (the plateau's :class:`~wetjax.sim.averaging.Averages`), and the final state."""

    field: str
    values: np.ndarray
    fluid: np.ndarray
    steady: list
    averages: list[Averages]
    state: object

    def transitions(self) -> list[tuple[float, float] | None]:
        """Per replica, the bracket (last value before, first value after) of the first flip of
        the phase along the ramp; None where it never flips."""
        fluid = self.fluid.reshape(self.fluid.shape[0], -1)
        values = np.broadcast_to(self.values.reshape(self.values.shape[0], -1), fluid.shape)
        out = []
        for r in range(fluid.shape[1]):
            flips = np.nonzero(fluid[:, r] != fluid[0, r])[0]
            out.append(None if not flips.size else
                       (float(values[flips[0] - 1, r]), float(values[flips[0], r])))
        return out


def ramp(scene: Scene, state, params: Params, field: str, values, dwell_steps: int,
         average: Average, criterion: str | steady_mod.Criterion, *, record=None,
         steady_quantity: str | None = None, chunk_steps: int = 10_000,
         progress: bool = False, on_plateau: Callable | None = None,
         checkpoint: str | None = None) -> RampResult:
    """Step ``field`` through ``values``, ``dwell_steps`` steps per plateau, each from the last
    state of the one before (so a ramp down and a ramp up trace a hysteresis loop).

    ``average`` is taken over every plateau (its window at most ``dwell_steps``); the phase of a
    plateau is ``criterion`` (a key of :data:`wetjax.studies.steady.CRITERIA` or a
    :class:`~wetjax.studies.steady.Criterion`) on its last window; ``steady_quantity`` (default:
    the criterion's quantity) is tested for drift over the plateau's windows.
    ``on_plateau(k, result_so_far)`` is called after every plateau (return True to stop).
    Every plateau's parameters are checked before anything runs.

    ``checkpoint``: a file (``.npz``) the ramp writes after every plateau (the state and the
    plateaus' averages, atomically: :mod:`wetjax.io.checkpoint`). Where it exists, the ramp
    resumes after its last plateau instead of from ``state``, and continues bit for bit as the
    uninterrupted ramp would; ``on_plateau`` first sees the stored plateaus again, in order
    (their ``state`` is None but for the last). A checkpoint of another ramp (scene, base
    parameters, field, values, dwell or average) is refused. Records (``record``) are not
    kept in it: a resumed ramp returns those of the plateaus it ran."""
    runner = _runner()
    plateaus = ramp_parameters(params, field, values)
    if not isinstance(average, Average):
        raise InvalidInputError("ramp needs an Average (what each plateau measures)")
    average.check(scene, dwell_steps)
    crit = steady_mod.CRITERIA.get(criterion) if isinstance(criterion, str) else criterion
    if not isinstance(crit, steady_mod.Criterion):
        raise InvalidInputError(f"unknown criterion {criterion!r}; choose from "
                                f"{sorted(steady_mod.CRITERIA)}")
    if crit.quantity not in average.quantities:
        raise InvalidInputError(f"the criterion reads {crit.quantity!r}: add it to the "
                                "Average's quantities")
    for p in plateaus:
        runner.check_cutoff(scene, state, p)
    from ..sim.stages import Stage, run_stages  # the step's modules, loaded when a ramp runs

    values = np.asarray(values, float)
    hooks = _plateau_hooks(field, values, crit, steady_quantity or crit.quantity, on_plateau)
    done = 0
    if checkpoint is not None:
        identity = _ramp_identity(scene, params, field, values, dwell_steps, average, crit)
        hooks.checkpoint = (checkpoint, identity, average.context(scene), state.batched)
        if os.path.exists(checkpoint):
            state, done = hooks.resume(checkpoint, scene, average)
            if hooks.replay(state):
                return hooks.result
    plan = [Stage(dwell_steps, p, average) for p in plateaus]
    if done < len(plan):
        run_stages(scene, state, plan, record, chunk_steps=chunk_steps, progress=progress,
                   hooks=hooks, start=(done, 0))
    return hooks.result


def _ramp_identity(scene, params, field, values, dwell_steps, average, crit) -> dict:
    """What a ramp's checkpoint must match to be resumed (JSON-able)."""
    return dict(scene=repr(scene), params=repr(params), field=field,
                values=np.asarray(values, float).tolist(), dwell_steps=int(dwell_steps),
                average=[average.window, average.blocks, average.sample_every,
                         list(average.quantities)], criterion=list(crit))


def _plateau_hooks(field, values, crit, quantity, on_plateau):
    """The stage hooks of a ramp: each plateau's phase and drift test from its averages, the
    result so far in ``.result``, ``on_plateau`` asked after every plateau."""
    from ..sim.stages import StageHooks

    class PlateauHooks(StageHooks):
        def __init__(self):
            self.fluid, self.steady, self.averages, self.result = [], [], [], None
            self.checkpoint = None  # (path, identity, averages' context, batched)

        def _partial(self, index, state) -> RampResult:
            return RampResult(field, values[:index + 1], np.asarray(self.fluid[:index + 1]),
                              self.steady[:index + 1], self.averages[:index + 1], state)

        def stage_finished(self, index, state, averages) -> bool:
            self.averages.append(averages)
            self.fluid.append(steady_mod.phase(averages, crit))
            self.steady.append(steady_mod.steady(averages, quantity, last=averages.windows)
                               .steady if averages.windows >= 3 else None)
            self.result = self._partial(index, state)
            if self.checkpoint is not None:
                self.save(state)
            return on_plateau is not None and bool(on_plateau(index, self.result))

        def save(self, state) -> None:
            from ..io import checkpoint as ckpt

            path, identity, _, _ = self.checkpoint
            extra = {f"plateau{k}/{name}": v for k, a in enumerate(self.averages)
                     for name, v in a.arrays().items()}
            ckpt.save(path, state, metadata=dict(ramp=identity, plateaus=len(self.averages)),
                      extra=extra, keep_previous=True)

        def resume(self, path, scene, average):
            """The stored state and the number of plateaus it holds (their results loaded)."""
            import json

            from ..io import checkpoint as ckpt
            from ..sim.averaging import Averages

            _, identity, context, batched = self.checkpoint
            state, meta, source, _ = ckpt.load_latest(path, scene)
            stored = meta.get("ramp", {})
            if json.dumps(stored, sort_keys=True) != json.dumps(identity, sort_keys=True):
                differ = sorted(k for k in identity if stored.get(k) != identity[k])
                raise InvalidInputError(f"{path} holds another ramp (its {', '.join(differ)} "
                                        "differ): remove it or give another checkpoint path")
            extra = ckpt.load_extra(source)
            for k in range(int(meta["plateaus"])):
                prefix = f"plateau{k}/"
                arrays = {n[len(prefix):]: v for n, v in extra.items() if n.startswith(prefix)}
                averages = Averages.from_arrays(average, context, batched, arrays)
                self.averages.append(averages)
                self.fluid.append(steady_mod.phase(averages, crit))
                self.steady.append(steady_mod.steady(averages, quantity, last=averages.windows)
                                   .steady if averages.windows >= 3 else None)
            return state, len(self.averages)

        def replay(self, state) -> bool:
            """``on_plateau`` for every stored plateau, as the uninterrupted ramp called it;
            True where it asked to stop (the ramp ends there)."""
            done = len(self.averages)
            for k in range(done):
                self.result = self._partial(k, state if k == done - 1 else None)
                if on_plateau is not None and bool(on_plateau(k, self.result)):
                    if k < done - 1:
                        raise InvalidInputError(
                            f"the ramp's checkpoint holds {done} plateaus, but on_plateau "
                            f"stops it after {k + 1}: its stop rule is not the one it ran with")
                    return True
            return False

    return PlateauHooks()


class Bracket(NamedTuple):
    """A transition located between two control values: ``low`` (the largest value on the
    low side) and ``high``; ``value`` the midpoint and ``error`` the half width."""

    low: float
    high: float

    @property
    def value(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def error(self) -> float:
        return 0.5 * abs(self.high - self.low)


def ramp_until(scene: Scene, state, params: Params, field: str, values, dwell_steps: int,
               average: Average, criterion: str | steady_mod.Criterion, *, fluid: bool,
               chunk_steps: int = 20_000, progress: bool = False,
               on_plateau: Callable | None = None,
               checkpoint: str | None = None) -> RampResult:
    """A :func:`ramp` of ``field`` through ``values`` that stops once every replica has
    reached the phase ``fluid`` (True: fluid, False: solid) on some plateau;
    ``on_plateau(k, partial)`` sees every plateau first; ``checkpoint`` as for :func:`ramp`."""
    def stop(k, partial):
        if on_plateau is not None:
            on_plateau(k, partial)
        phases = np.asarray(partial.fluid).reshape(len(partial.fluid), -1)
        return bool(np.all(np.any(phases == fluid, axis=0)))

    return ramp(scene, state, params, field, np.asarray(values, float), dwell_steps, average,
                criterion, chunk_steps=chunk_steps, progress=progress, on_plateau=stop,
                checkpoint=checkpoint)


def first_flips(result: RampResult, to_fluid: bool, before=None) -> list:
    """Per replica the :class:`Bracket` of the first plateau in the phase ``to_fluid`` (fluid
    or solid): between it and the plateau before (for the first plateau: ``before``, the value
    the ramp started from, per replica; without it the plateau's own value); None where the
    phase never came."""
    fluid = np.asarray(result.fluid).reshape(len(result.values), -1)
    values = np.asarray(result.values, float).reshape(len(result.values), -1)
    values = np.broadcast_to(values, fluid.shape)
    out = []
    for r in range(fluid.shape[1]):
        hit = np.nonzero(fluid[:, r] == to_fluid)[0]
        if not hit.size:
            out.append(None)
            continue
        k = hit[0]
        if k:
            previous = values[k - 1, r]
        else:
            previous = values[k, r] if before is None else np.broadcast_to(
                np.asarray(before, float), (fluid.shape[1],))[r]
        out.append(Bracket(*sorted((float(previous), float(values[k, r])))))
    return out


class Loop(NamedTuple):
    """A hysteresis loop (:func:`loop`): the first leg (toward ``first_to``: the phase it
    ramps into) and the way back, and per replica the brackets of the two transitions."""

    first: RampResult
    back: RampResult | None
    first_to: bool
    first_flip: list
    back_flip: list


def loop(scene: Scene, state, params: Params, field: str, first_values, back_values,
         dwell_steps: int, average: Average, criterion: str | steady_mod.Criterion, *,
         first_to_fluid: bool, chunk_steps: int = 20_000, progress: bool = False,
         on_plateau: Callable | None = None, checkpoint: str | None = None) -> Loop:
    """A hysteresis loop in ``field``: step through ``first_values`` until every replica is in
    the phase ``first_to_fluid`` (a tilt or gravity raised until a channel flows, Figs. 3.14-3.16;
    a drive lowered until a box freezes, Figs. 4.24-4.25), then from that state through
    ``back_values(last)`` (a function of the first leg's last value, per replica) until every
    replica is back in the other phase. ``on_plateau(leg, k, partial)`` sees every plateau
    (``leg``: "first" or "back"). ``checkpoint`` (``loop.npz``): each leg keeps one, as
    :func:`ramp` does (``loop.first.npz``, ``loop.back.npz``), and a loop run again resumes
    where it stopped."""
    def leg(name):
        return None if on_plateau is None else (lambda k, partial: on_plateau(name, k, partial))

    def leg_checkpoint(name):
        if checkpoint is None:
            return None
        root, ext = os.path.splitext(checkpoint)
        return f"{root}.{name}{ext or '.npz'}"

    first = ramp_until(scene, state, params, field, first_values, dwell_steps, average,
                       criterion, fluid=first_to_fluid, chunk_steps=chunk_steps,
                       progress=progress, on_plateau=leg("first"),
                       checkpoint=leg_checkpoint("first"))
    first_flip = first_flips(first, to_fluid=first_to_fluid)
    phases = np.asarray(first.fluid)[-1]
    if np.any(phases != first_to_fluid):
        return Loop(first, None, first_to_fluid, first_flip, [None] * len(first_flip))
    last = np.asarray(first.values[-1], float)
    back = ramp_until(scene, first.state, params, field, back_values(last), dwell_steps,
                      average, criterion, fluid=not first_to_fluid, chunk_steps=chunk_steps,
                      progress=progress, on_plateau=leg("back"),
                      checkpoint=leg_checkpoint("back"))
    return Loop(first, back, first_to_fluid, first_flip,
                first_flips(back, to_fluid=not first_to_fluid, before=last))
