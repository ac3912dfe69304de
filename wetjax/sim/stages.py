"""The stage loop: a protocol as a plan of stages, run one after the other through :func:`run`.

A plan is a list of :class:`Stage` (steps, parameters, what to average over it). Every protocol
that changes parameters in steps runs through :func:`run_stages`: the yield ramps of
``studies.yielding``, a scene file's stages and ramp plateaus (``jobs.job``). What a caller does
between chunks and stages (outputs, checkpoints, a log) it passes as :class:`StageHooks`; a run
resumed inside a stage passes ``start=(stage, steps done in it)``. The neighbour cutoff a plan
needs is :func:`plan_rupture_separation`, the one place it is worked out.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import NamedTuple

from ..errors import InvalidInputError
from ..model.parameters import Params, max_value
from ..model.scene import Scene
from .averaging import Average, Averager, Averages
from .progress import Progress
from .recording import Record, concat
from .runner import RunResult, averager_for, checked_record, run
from .state import SimState


class Stage(NamedTuple):
    """One stage of a plan: ``steps`` steps at ``params``; ``average`` (a :class:`Average`)
    is accumulated over the stage (windows counted from its first step), None: nothing."""

    steps: int
    params: Params
    average: Average | None = None


class StageHooks:
    """What :func:`run_stages` calls on the host; subclass and override what you need (every
    method does nothing by default)."""

    def stage_started(self, index: int, state: SimState, done: int,
                      averager: Averager | None) -> None:
        """Stage ``index`` starts (``done`` > 0: it is resumed that many steps in) from
        ``state``; ``averager`` accumulates its :class:`Average` (None without one)."""

    def chunk_done(self, index: int, state: SimState, records: dict,
                   averager: Averager | None) -> bool:
        """A chunk of stage ``index`` ended at ``state`` with ``records``; True stops the
        plan there (``run_stages`` returns what it has)."""
        return False

    def stage_finished(self, index: int, state: SimState, averages: Averages | None) -> bool:
        """Stage ``index`` ran to its end at ``state``; ``averages``: its windows (None without
        an average). True stops the plan before the next stage."""
        return False


def plan_rupture_separation(params: Iterable[Params]) -> float:
    """The largest rupture separation S_c (thesis eq. 1.11's cut, units of the disk diameter)
    of any parameters a plan will run: the neighbour cutoff a state must be built with
    (``initial_state(max_rupture_separation=...)``) so that no stage's bridges leave the list."""
    return max(max_value(p.rupture_separation) for p in params)


def _as_stage(stage) -> Stage:
    if isinstance(stage, Stage):
        return stage
    if isinstance(stage, tuple) and len(stage) == 2:
        return Stage(*stage)
    raise InvalidInputError(f"a stage is a wetjax.Stage or (steps, params), got {stage!r}")


def run_stages(
    scene: Scene,
    state: SimState,
    stages: Sequence[Stage | tuple[int, Params]],
    record: Record | None = None,
    *,
    chunk_steps: int = 10_000,
    progress: bool | Progress = False,
    average: Average | None = None,
    hooks: StageHooks | None = None,
    start: tuple[int, int] = (0, 0),
) -> RunResult:
    """Run ``stages`` (:class:`Stage` or (steps, params)) one after the other, each from the
    previous stage's final state; stages of 0 steps are skipped. ``record``, ``chunk_steps`` and
    ``progress`` as for :func:`run`; the records of all stages are joined, and the result's
    averages are those of the last stage that averaged. ``average`` is a shorthand for the
    last stage's (the measurement after the preparation). ``hooks``: a :class:`StageHooks`.
    ``start = (stage, done)``: begin ``done`` steps into stage ``stage`` (a resumed run; the
    state is the one reached there)."""
    plan = [_as_stage(s) for s in stages]
    if average is not None:
        if not plan or plan[-1].average is not None:
            raise InvalidInputError("run_stages: average= is the last stage's; that stage "
                                    "already has one")
        plan[-1] = plan[-1]._replace(average=average)
    hooks = StageHooks() if hooks is None else hooks
    record = checked_record(scene, record)
    first, done = start
    records: list[dict] = []
    averages = None
    for index in range(first, len(plan)):
        stage = plan[index]
        done = done if index == first else 0
        if stage.steps - done <= 0:
            continue
        averager = averager_for(scene, state, stage.params, stage.steps - done, record,
                                stage.average, done=done)
        hooks.stage_started(index, state, done, averager)
        stopped = []

        def on_chunk(new, recs, index=index, averager=averager, stopped=stopped):
            if hooks.chunk_done(index, new, recs, averager):
                stopped.append(True)
                return True
            return False

        res = run(scene, state, stage.params, stage.steps - done, record,
                  chunk_steps=chunk_steps, progress=progress, on_chunk=on_chunk,
                  average=averager)
        state = res.state
        records.append(res.records)
        averages = res.averages if averager is not None else averages
        if stopped or hooks.stage_finished(index, state, res.averages):
            break
    return RunResult(state, concat(records, state.batched), averages)
