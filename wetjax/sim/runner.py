"""Runner: initial states, compiled chunks of steps, the host loop, batches and gradients.

``run`` compiles ``jit(lax.scan)`` over a chunk of steps, records the observables of a
:class:`~wetjax.sim.recording.Record` every ``Record.every`` steps on the device, and loops over
chunks on the host for progress, neighbour overflow repair (reallocate, re-run the chunk: no step
is lost), instability stops and a per-chunk hook (outputs, checkpoints). It is the one host loop:
scene-file jobs, replica workers and the yield search all run through it (``run_stages`` for
protocols of several parameter stages). ``simulate`` is the same dynamics as one pure function
(no host loop), for ``jax.grad`` and ``jax.vmap``; its chunks are rematerialised
(``jax.checkpoint``) so reverse mode stores one state per record instead of one per step.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import (
    FLOW_SKIN_FRACTION,
    EnergyGrowthError,
    FlowTooFastError,
    InvalidInputError,
    LostBridgeError,
    UnstableRunError,
)
from ..model.parameters import Params, max_value, validate_params
from ..model.scene import Scene
from . import averaging, compile_budget, neighbors, observables, sharding
from .averaging import Average, Averager, Averages
from .chunks import (  # noqa: F401  (re-exported: the runner is the simulation's entry point)
    _compiled_averaged_chunk,
    _compiled_chunk,
    check_run,
    checked_record,
    simulate,
)
from .initial import (  # noqa: F401  (re-exported)
    BATCH_AXIS,
    DEFAULT_SKIN,
    _cast_params,
    _check_cutoff,
    _param_axes,
    check_cutoff,
    check_overlaps,
    grown,
    initial_state,
    initial_states,
    interaction_range,
    reallocate,
    replicate,
    validate_input,
)
from .progress import Progress  # noqa: F401  (re-exported)
from .recording import Record, concat, up_to
from .state import SimState

# host values of state arrays: a plain np.asarray, or a gather when the batch is split over
# several processes (wetjax.parallel.distributed)
_host = sharding.to_host


class RunResult(NamedTuple):
    """Final state, host-side records (leading axes: [batch,] record) and the time averages of
    an ``average`` (:class:`~wetjax.sim.averaging.Averages`; None without)."""

    state: SimState
    records: dict
    averages: Averages | None = None

    def __getitem__(self, key):  # result["kinetic_energy"]
        if isinstance(key, str):
            return self.records[key]
        return tuple.__getitem__(self, key)


def chunk_length(steps: int, record: Record, chunk_steps: int) -> int:
    """Steps per compiled chunk: a whole number of record intervals, about ``chunk_steps``."""
    unit = record.every or min(max(chunk_steps, 1), max(steps, 1))
    return max(unit, (chunk_steps // unit) * unit)


def _spread(state: SimState):
    """Twice the largest speed of a mobile disk relative to the mobile disks' centre of mass:
    a bound on any two disks' relative speed."""
    drift = observables.center_of_mass_velocity(None, state, None)
    dv = jnp.where(state.mobile[:, None], state.velocity - drift, 0.0)
    return 2.0 * jnp.sqrt(jnp.max(jnp.sum(dv * dv, axis=-1)))


_SPREAD = {False: jax.jit(_spread), True: jax.jit(jax.vmap(_spread))}


def _relative_speed_bound(state: SimState) -> float:
    """The largest relative speed two disks of any replica can have (host float)."""
    return float(np.max(_host(_SPREAD[state.batched](state))))


SLOTS = ("auto", "dense")
"""``run(slots=...)``: "auto" lets the fast path carry float64 neighbour slots in two levels
where it pays; "dense" keeps one dense block (an A/B of the layout: benchmarks/compare.py,
benchmarks/two_level_ab.py). Both give the same trajectory bit for bit."""

MAX_REGROWTHS = 6
"""Growths of the neighbour list for one chunk after which the run is declared unstable: each
adds a quarter, so six are 3.8x the slots a chunk started with; a chunk that still overflows
has disks crowding through each other, which no capacity repairs."""

LEVELS_HEADROOM = 1.5
"""Overflow columns of the two-level slots per disk over the main width at the start of a run
(plus 16): a flowing run's occupancies fluctuate, and an overflow costs a re-run and a
recompilation."""


_LEVELS_USED: dict = {}


def _levels(scene: Scene, state: SimState, headroom: float, slots: str = "auto"):
    """The two-level slots (W, M) the fast path uses for this state's list, or None (the dense
    slots). Float64 scenes only: with float32 pair arithmetic (``float32``, ``mixed``) the slots
    are cheap and the overflow block's own kernels ate the saving (5060 disks, alternating in
    one process: float32 dry 1.08x, wet 0.99x; mixed 1.23x, 1.08x of the dense slots' time).
    The levels last used for lists of this shape are kept while they still fit with a fifth of
    their columns to spare: (W, M) is part of the compiled chunk's key, and a run
    continued chunk by chunk (a benchmark, a ramp's plateaus) would otherwise recompile
    whenever the occupancies moved a little (seconds each)."""
    if slots == "dense" or scene.dtype != "float64":
        return None
    idx = _host(state.neighbors.idx)
    key = idx.shape[-2:]
    kept = _LEVELS_USED.get(key)
    if kept is not None and headroom == LEVELS_HEADROOM and neighbors.levels_fit(idx, *kept):
        return kept
    levels = neighbors.choose_levels(idx, headroom)
    _LEVELS_USED[key] = levels
    return levels


def run(
    scene: Scene,
    state: SimState,
    params: Params,
    steps: int,
    record: Record | None = None,
    *,
    chunk_steps: int = 10_000,
    progress: bool | Progress = False,
    on_chunk=None,
    average: Average | Averager | None = None,
    on_window=None,
    check_energy: bool = True,
    slots: str = "auto",
) -> RunResult:
    """Advance ``state`` by ``steps`` steps, recording ``record`` (a :class:`wetjax.Record`;
    None: only time and step at the end of every chunk) and averaging ``average`` (a
    :class:`wetjax.Average`: time averages accumulated in the loop, returned as
    ``result.averages``; or the :class:`~wetjax.sim.averaging.Averager` of an earlier run to
    continue its open windows, as a resumed job does). Windows are counted from the run's first
    step; steps after the last whole window are not reported. ``on_window(averages)`` is called
    on the host with the windows each chunk finished (stream them while a long run goes on).

    Batched states (from ``initial_states``) run as one vmapped program with one shared rebuild
    decision; parameters may then be 1-D arrays (one value per replica).

    ``on_chunk(state, records)`` is called on the host after every completed chunk with the
    state and that chunk's records (outputs and checkpoints hook in here); if it returns True the
    run stops there and returns what it has. ``progress``: a bar on interactive terminals (True,
    or a :class:`Progress` shared by several runs).

    Raises :class:`UnstableRunError` (with the step, the time and the last good state) when the
    run produces NaN or inf, :class:`FlowTooFastError` (one of them) when, after a chunk, two
    disks could move apart or together by more than half the neighbour skin in one step (the
    flow outgrew the time step), :class:`EnergyGrowthError` when a chunk created energy that
    neither the body forces injected nor the books account for (``check_energy``: more than
    ``ENERGY_GROWTH_FRACTION`` of the energies involved; an instability that no single step
    shows as a jump), and :class:`LostBridgeError` if a bridge ever leaves the list.

    ``slots``: the neighbour slots' layout in the loop, "auto" (two levels where they pay) or
    "dense" (``SLOTS``); the trajectory is the same bit for bit.
    """
    record = _checked_run(scene, state, params, steps, record, slots)
    compile_budget.release_if_near_limit()  # a long-lived process: compile, do not segfault
    every = record.every
    batched = state.batched
    axes = _param_axes(params) if batched else None
    cparams = _cast_params(scene, params)
    averager = averager_for(scene, state, params, steps, record, average)
    chunk = _chunk(steps, record, averager, chunk_steps)
    records: list[dict] = []
    lists = _ListCapacity(scene, state, slots)
    bar = progress if isinstance(progress, Progress) else Progress(
        progress, steps, state.n * (state.derivatives.shape[0] if batched else 1))
    done = 0
    bar.begin(chunk)
    while done < steps:
        n = min(chunk, steps - done)
        n_rec, k = (1, n) if every is None else (n // every, every)
        attempt = _attempt(scene, record, averager, axes, cparams, state, lists.levels, n,
                           n_rec, k)
        new, recs, sums, ring, energies = attempt(False)
        overflow = bool(jnp.any(neighbors.overflowed(new.neighbors)))
        if not overflow and np.any(_host(new.failed_step) >= 0):
            # a block looked bad: re-run the chunk with every step checked (compiled only now),
            # which finds the exact step, or shows that the block was fine after all
            new, recs, sums, ring, energies = attempt(True)
            overflow = bool(jnp.any(neighbors.overflowed(new.neighbors)))
        if overflow:
            state = lists.repair(state, new, bar, records)
            continue  # re-run this chunk with the larger list: no step is lost
        lists.regrown = 0
        recs = sharding.tree_to_host(recs)
        _check_chunk(state, new, recs, energies, k, records, check_energy)
        if averager is not None:
            _add_chunk(averager, sums, ring, state, on_window)
        _check_flow_speed(new, params, records, recs)
        records.append(recs)
        state = new
        done += n
        bar.update(n, float(np.max(_host(state.time))))
        if on_chunk is not None and on_chunk(state, recs):
            break
    return RunResult(state, concat(records, batched),
                     None if averager is None else averager.finished)


def _chunk(steps: int, record: Record, averager: Averager | None, chunk_steps: int) -> int:
    """Steps per chunk: ``chunk_steps`` cut to whole record intervals and, with an average,
    whole sampling intervals of both."""
    if averager is None:
        return chunk_length(steps, record, chunk_steps)
    sample = averager.average.sample_every
    unit = math.lcm(record.every or sample, sample)
    return max(unit, (chunk_steps // unit) * unit)


def _add_chunk(averager: Averager, sums, ring, state: SimState, on_window) -> None:
    """A chunk's block sums and autocorrelation ring into ``averager`` (its blocks counted
    from ``state``, the chunk's input), and the windows it closed to ``on_window``."""
    averager.add(sums, first_block_of(averager, state))
    averager.ring = ring
    if on_window is not None:
        fresh = averager.pop_fresh()
        if fresh is not None:
            on_window(fresh)


def _checked_run(scene, state, params, steps, record, slots) -> Record:
    """``record`` checked, after everything about a run that can be checked on the host."""
    validate_params(params)
    if slots not in SLOTS:
        raise InvalidInputError(f"run: slots must be one of {SLOTS}, got {slots!r}")
    record = checked_record(scene, record)
    if not isinstance(steps, int | np.integer) or steps < 0:
        raise InvalidInputError(f"steps must be a non-negative integer, got {steps!r}")
    if record.every is not None and steps % record.every:
        raise InvalidInputError("record.every must divide steps")
    _check_cutoff(scene, state, params)
    if not state.batched and params.batch_size() is not None:
        raise InvalidInputError("batched params need a batched state (initial_states)")
    return record


def first_block_of(averager: Averager, state: SimState) -> int:
    """The first averaging block of the chunk that starts at ``state``."""
    return averager.chunk_arguments(int(np.max(_host(state.step))))[1]


def _attempt(scene, record, averager, axes, cparams, state, levels, n, n_rec, k):
    """``attempt(checked)``: the compiled chunk of ``n`` steps from ``state`` (``checked``: every
    step checked for instability), returning (state, records, averaging sums, ring,
    energies)."""
    if averager is None:
        def attempt(checked):
            new, recs, energies = _compiled_chunk(scene, record, n_rec, k, axes,
                                                  checked, levels)(state, cparams)
            return new, recs, None, None, energies
        return attempt
    taken, first_block = averager.chunk_arguments(int(np.max(_host(state.step))))
    n_slots = averaging.slots_in_chunk(averager.average, n // averager.average.sample_every)

    def attempt(checked):
        fn = _compiled_averaged_chunk(scene, record, averager.average, n_rec, k, n_slots,
                                      axes, checked, levels)
        return fn(state, cparams, averager.ring, taken, first_block)
    return attempt


class _ListCapacity:
    """The neighbour list's capacity during a run: the two-level slots in use and the repair
    of an overflowed chunk (more overflow columns, or a longer list)."""

    def __init__(self, scene: Scene, state: SimState, slots: str):
        self.scene, self.slots = scene, slots
        self.headroom = LEVELS_HEADROOM
        self.regrown = 0  # growths of the list for the chunk at hand
        self.levels = _levels(scene, state, self.headroom, slots)

    def repair(self, state: SimState, new: SimState, bar: Progress, records) -> SimState:
        """The state to re-run an overflowed chunk from (``new``: the chunk's end)."""
        if neighbors.only_two_level_overflowed(new.neighbors):
            # the list had room, its overflow block did not: the same list, twice the
            # headroom for the disks beyond the main width (the sums are the same for any
            # levels, so a resumed run that chooses its own still matches bit for bit)
            self.headroom *= 2.0
            self.levels = _levels(self.scene, state, self.headroom, self.slots)
            bar.note("more overflow columns for the two-level slots: recompiling")
            return state
        mesh = sharding.mesh_of(state)
        # headroom: a quarter more slots than the list had, so that a densifying or
        # flowing run reallocates (and recompiles) rarely. A function of the state alone:
        # a run resumed from a checkpoint grows its list exactly as the uninterrupted run
        # does (the capacity is part of what the checkpoint restores)
        capacity = state.neighbors.idx.shape[-1]
        target = capacity + max(2, capacity // 4)
        self.regrown += 1
        if capacity >= state.n or self.regrown > MAX_REGROWTHS:
            # a list holding every other disk cannot overflow by capacity: the chunk
            # itself went wrong (disks jumped through each other, out of the cells)
            step, t = int(np.max(_host(state.step))), float(np.max(_host(state.time)))
            raise UnstableRunError(
                step, t, state, concat(records, state.batched), message=(
                    f"the neighbour list kept overflowing ({self.regrown} times) after growing "
                    f"to {capacity} slots per disk for {state.n} disks in the chunk from step "
                    f"{step} (t = {t:.6g}): the disks crowd faster than any list can follow, so "
                    "the time step is too large for the speeds reached; the state at the start "
                    "of that chunk is attached"))
        if mesh is not None and not state.derivatives.is_fully_addressable:
            state = sharding.tree_to_host(state)  # split over processes: whole batch here
        state = grown(self.scene, state, target)
        self.levels = _levels(self.scene, state, self.headroom, self.slots)
        bar.note(f"neighbour list grown to {state.neighbors.idx.shape[-1]} slots per disk: "
                 "recompiling")
        if mesh is not None:  # keep a split batch split
            state = sharding.shard_batch(state, mesh)
        return state


def _check_chunk(state, new, recs, energies, every, records, check_energy) -> None:
    """Raise if the chunk from ``state`` to ``new`` went unstable, lost a bridge or created
    energy (``records``: those before the chunk, for the error)."""
    batched = state.batched
    failed = _host(new.failed_step)
    if np.any(failed >= 0):
        start = int(np.max(_host(state.step)))
        records.append(up_to(recs, start, every, batched))
        first = int(failed[failed >= 0].min())
        raise UnstableRunError(
            first, float(np.max(_host(new.time))), new, concat(records, batched)
        )
    if bool(jnp.any(new.books.lost_bridges > 0)):
        raise LostBridgeError(
            f"a bridged pair left the neighbour list before it ruptured, between steps "
            f"{int(np.max(_host(state.step)))} and {int(np.max(_host(new.step)))}: "
            "a disk moved further than the list's skin in one step, so the time step is too "
            "large for the speeds reached; the state at the start of that chunk is attached",
            state, concat(records, batched))
    if check_energy:
        # the records are joined only if the check fails (joining every chunk's records
        # at every chunk would grow quadratically with the run)
        _check_energy_growth(state, new, energies, lambda: concat(records, batched))


def _check_flow_speed(new, params, records, recs) -> None:
    """Raise :class:`FlowTooFastError` if two disks of ``new`` could close half the skin in
    one step."""
    speed = _relative_speed_bound(new)
    dt = max_value(params.dt)
    if speed * dt > FLOW_SKIN_FRACTION * new.skin:
        records.append(recs)
        raise FlowTooFastError(int(np.max(_host(new.step))),
                               float(np.max(_host(new.time))), new,
                               concat(records, new.batched), speed, dt, new.skin)


# the energy-growth check: a chunk whose total energy grew, beyond the work of the body forces
# minus what the books dissipated, by more than this fraction of the energies involved is
# unstable. Integration error at the guard's time steps is orders of magnitude smaller (the
# accuracy study: relative energy errors <= 1e-3 per unit time), a blow-up creates energy of
# the order of everything else.
ENERGY_GROWTH_FRACTION = 0.1


def _check_energy_growth(start: SimState, end: SimState, energies, records) -> None:
    """Raise :class:`EnergyGrowthError` if the chunk from ``start`` to ``end`` created energy
    (``records()``: the records up to ``start``, for the error)."""
    (ke0, u0, size0), (ke1, u1, size1) = (tuple(_host(x, float) for x in e) for e in energies)
    b0, b1 = start.books, end.books
    injected = _host(b1.injected, float) - _host(b0.injected, float)
    dissipated = _host(b1.dissipated, float) - _host(b0.dissipated, float)
    created = (ke1 + u1) - (ke0 + u0) - (injected - dissipated)
    # the energies involved: the potential's terms by size (repulsion and bridge energies
    # cancel in a resting wet pile, where |u| would make integration noise look like growth)
    scale = ke0 + size0 + ke1 + size1 + np.abs(injected) + np.abs(dissipated)
    bad = created > ENERGY_GROWTH_FRACTION * scale + 1e-12 * start.n
    if np.any(bad):
        k = int(np.argmax(np.where(bad, created / np.maximum(scale, 1e-300), -np.inf)))
        pick = (lambda x: float(np.ravel(x)[k])) if np.ndim(created) else float
        raise EnergyGrowthError(
            int(np.max(_host(start.step))), int(np.max(_host(end.step))),
            float(np.max(_host(start.time))), start, records(), pick(created),
            pick(ke1), pick(ke0), k if np.ndim(created) else None)


def averager_for(scene, state, params, steps, record, average, done: int = 0
                 ) -> Averager | None:
    """The host side of ``average`` (an :class:`Average`, or the :class:`Averager` of a run to
    continue) for a run of ``steps`` steps from ``state``, checked against the scene, the run
    and ``record`` (a checked :class:`Record`). ``done``: steps of the averaged stage already
    behind ``state`` (a resumed stage: its windows count from the stage's first step)."""
    if average is None:
        return None
    if isinstance(average, Averager):
        averager = average
    elif isinstance(average, Average):
        average.check(scene, steps + done)  # the whole stage's windows
        batch = state.derivatives.shape[0] if state.batched else None
        averager = Averager(scene, average, int(np.max(_host(state.step))) - done,
                            _host(state.time) - done * _host(params.dt), _host(params.dt),
                            batch)
    else:
        raise InvalidInputError(f"average must be a wetjax.Average, got {type(average).__name__}")
    spec = averager.average
    if steps % spec.sample_every:
        raise InvalidInputError(f"the run's {steps} steps are not a whole number of samples "
                                f"(Average.sample_every = {spec.sample_every})")
    if record.every is not None and record.every % spec.sample_every:
        raise InvalidInputError(f"record.every ({record.every}) must be a multiple of "
                                f"Average.sample_every ({spec.sample_every})")
    if averager.ring is None and spec.autocorrelation is not None:
        averager.ring = averaging.empty_ring(spec, state.time.dtype, averager.batch)
    return averager
