"""Yield detection and yield thresholds of piles (thesis chapter 2).

A pile *yields* when its centre of mass runs away downhill: a mobile-disk centre of mass that has
moved more than ``runaway`` (default half a diameter) along x by the end of the run. For wet
piles a second criterion is checked alongside: the bridges between the floor and the deepest
layer (a wet pile fails there, eq. 2.6). Thresholds are found by batched bisection: every
iteration evaluates several interior points of the bracket as one vmapped program.

How the load is applied matters: switching a tilted gravity on at t = 0 on an undamped pile is a
sudden (dynamic) loading whose overshoot lowers wet thresholds by up to 13 % near theta_c
(measured). :class:`Loading` describes the quasi-static alternative used for the regular piles:
settle under untilted gravity with drag, then raise the tilt in small steps, then hold.
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InvalidInputError
from ..model import bridges as bridge_ops
from ..model.boundaries import tallest
from ..model.parameters import Params
from ..model.particles import Particles
from ..model.scene import Scene
from ..sim import compile_budget, observables
from ..sim.recording import Record
from ..sim.runner import initial_state, initial_states, reallocate, run, simulate
from ..sim.stages import run_stages


class Loading(NamedTuple):
    """A loading protocol run before the yield criterion is read (times in simulation units).

    1. ``settle_time``: gravity on, untilted (tilt = 0), background drag ``settle_drag``; with
       ``settle_ramp_stages`` = n > 0 gravity rises in n equal steps over the first half of it
       (soft Hertz contacts bounce by ~ twice their static overlap when the full weight comes at
       once, which breaks bridges of S_c = 0.01);
    2. ``ramp_time``: the tilt rises from 0 to its final value in ``ramp_stages`` equal steps,
       with the run's own drag (``params.drag``);
    3. the hold of ``t_end`` (the argument of :func:`yields`) at the final tilt.

    The centre-of-mass reference for the runaway criterion is taken after settling.
    ``Loading()`` (all zero) is the sudden loading: tilted gravity from t = 0.
    """

    settle_time: float = 0.0
    ramp_time: float = 0.0
    ramp_stages: int = 10
    settle_drag: float = 0.5
    settle_ramp_stages: int = 0

    def settle_count(self) -> int:
        """How many of :meth:`stages` belong to the settling."""
        if self.settle_time <= 0:
            return 0
        return int(self.settle_ramp_stages) + 1 if self.settle_ramp_stages > 0 else 1

    def last_ramp_time(self) -> float:
        """The ramp's last step, which :meth:`stages` runs as the first part of the hold."""
        return self.ramp_time / max(1, self.ramp_stages) if self.ramp_time > 0 else 0.0

    def stages(self, params: Params, dt: float, hold_time: float):
        """[(steps, params)] for settle, ramp and hold; stages of zero length are kept (they run
        no step) so that the first :meth:`settle_count` entries are always the settling."""

        def steps(t):
            return int(round(t / dt))

        out = []
        if self.settle_time > 0:
            settle = params.replace(tilt=0.0 * jnp.asarray(params.tilt),
                                    drag=self.settle_drag + 0.0 * jnp.asarray(params.drag))
            n = int(self.settle_ramp_stages)
            if n > 0:
                for k in range(1, n + 1):
                    out.append((steps(0.5 * self.settle_time / n), settle.replace(
                        gravity=jnp.asarray(params.gravity) * (k / n))))
                out.append((steps(0.5 * self.settle_time), settle))
            else:
                out.append((steps(self.settle_time), settle))
        if self.ramp_time > 0:
            n = max(1, int(self.ramp_stages))
            for k in range(1, n):  # the last ramp stage is the first part of the hold
                out.append((steps(self.ramp_time / n),
                            params.replace(tilt=jnp.asarray(params.tilt) * (k / n))))
        out.append((max(1, steps(hold_time + self.last_ramp_time())), params))
        return out


SUDDEN = Loading()


class YieldResult(NamedTuple):
    yielded: np.ndarray  # (B,) bool: centre-of-mass runaway
    # (B,) downhill displacement of the centre of mass (a runaway: when it was retired)
    displacement: np.ndarray
    floor_bridges_start: np.ndarray  # (B,) bridges between the floor and mobile disks
    floor_bridges_end: np.ndarray


def floor_bridge_count(state) -> np.ndarray:
    """Bridges between immobilized and mobile disks, per replica (batched state)."""
    return np.asarray(bridge_ops.to_immobile(state.bridges, state.neighbors.idx, state.mobile))


def yields(scene: Scene, particles, params: Params, t_end: float, *,
           runaway: float = 0.5, loading: Loading = SUDDEN,
           retire: float | None = None) -> YieldResult:
    """Run a batch (params may hold 1-D arrays; particles one configuration or one per replica)
    through ``loading`` and a hold of ~t_end and report which replicas yielded.

    A replica whose centre of mass has moved more than ``retire`` (default twice ``runaway``)
    before the hold ends has yielded beyond doubt and is retired (parked, later dropped from the
    batch: see :func:`_hold`): its ``displacement`` and ``floor_bridges_end`` are those at that
    moment. ``retire=math.inf`` keeps every replica to the end."""
    dt = float(np.max(np.asarray(params.dt)))
    states = initial_states(scene, particles, params,
                            batch_size=params.batch_size() or 1)
    stages = loading.stages(params, dt, t_end)
    settle = loading.settle_count()
    states = run_stages(scene, states, stages[:settle], chunk_steps=5000).state
    start_bridges = floor_bridge_count(states) if scene.wet else None
    com0 = _com(states)
    *ramp, (hold_steps, hold_params) = stages[settle:]
    states = run_stages(scene, states, ramp, chunk_steps=5000).state
    held = _hold(scene, states, hold_params, [hold_steps], com0,
                 _retire_length(runaway, retire), floor_bridges=scene.wet)
    disp = held.displacement[0]
    zeros = np.zeros_like(disp, dtype=int)
    return YieldResult(disp > runaway, disp,
                       start_bridges if start_bridges is not None else zeros,
                       held.floor_bridges if scene.wet else zeros)


def _retire_length(runaway: float, retire: float | None) -> float:
    retire = 2.0 * runaway if retire is None else float(retire)
    if not retire > runaway:
        raise InvalidInputError(f"retire must exceed the runaway length {runaway:g}, got "
                                f"{retire!r}")
    return retire


class _Held(NamedTuple):
    displacement: np.ndarray  # (readings, B)
    floor_bridges: np.ndarray | None  # (B,) at the end or at retirement


def _subset(tree, keep: np.ndarray):
    """The replicas ``keep`` of a batched pytree (a state, or params whose 1-D fields are
    per replica)."""
    idx = np.flatnonzero(keep)
    return jax.tree_util.tree_map(lambda x: x[idx] if np.ndim(x) >= 1 else x, tree)


def _hold(scene: Scene, states, params: Params, ends, com0, retire: float, *,
          floor_bridges: bool = False, on_reading=None) -> _Held:
    """The hold of a yield test: run ``states`` (batched) with ``params`` and read the
    centre-of-mass displacement from ``com0`` after each step count of ``ends`` (increasing).

    A replica that has moved more than ``retire`` has yielded beyond doubt, and running it on
    is not only wasted: a runaway pile speeds up without bound, so it forces the shared
    neighbour rebuilds ever more often, and its disks thrown above the cell list's height
    crowd its top row and inflate the common list's width (a dry N = 200 pile at 12 deg took
    the width from 10 to 64 slots by t = 400, 8x the cost per step for the whole batch). So
    after the chunk in which it passes ``retire`` a replica is parked (all its disks immobile
    and at rest: no force, no motion, no rebuild; same shapes, nothing recompiles) and its
    later readings keep the displacement it had then. Once half of the batch is parked and at
    least :data:`DROP_MIN_STEPS` steps remain, the parked replicas leave the batch and the others
    continue with a list reallocated for them (a new batch shape compiles once). The other
    replicas' trajectories change only at round-off (the batch's shared rebuild decisions)."""
    b = int(np.asarray(com0).size)
    alive = np.arange(b)  # the original replicas in the batch now
    parked = np.zeros(b, bool)  # per replica in the batch now
    readings = np.full((len(ends), b), np.nan)
    bridges = np.zeros(b, int) if floor_bridges else None
    start_step = int(np.max(np.asarray(states.step)))
    ends = [int(e) for e in ends]

    def moved(state):
        return _com(state) - com0[alive]  # NaN where parked (all immobile)

    def passed(state, records=None):
        return bool(np.any(moved(state) > retire))

    done = 0
    for r, end in enumerate(ends):
        while done < end and not parked.all():
            states = run(scene, states, _subset(params, np.isin(np.arange(b), alive)),
                         end - done, chunk_steps=5000, on_chunk=passed).state
            done = int(np.max(np.asarray(states.step))) - start_step
            d = moved(states)
            gone = d > retire
            if not gone.any():
                continue  # the run went to `end` (the loop ends)
            if floor_bridges:
                bridges[alive[gone]] = floor_bridge_count(states)[gone]
            readings[r:, alive[gone]] = d[gone][None, :]
            parked |= gone
            states = _park(states, gone)
            if 2 * parked.sum() >= parked.size and not parked.all() \
                    and ends[-1] - done >= DROP_MIN_STEPS:
                states, _ = reallocate(scene, _subset(states, ~parked), 0)
                alive, parked = alive[~parked], parked[~parked]
        live = ~parked
        readings[r, alive[live]] = moved(states)[live]
        if on_reading is not None:
            on_reading(r, readings[r])
    if floor_bridges and (~parked).any():
        bridges[alive[~parked]] = floor_bridge_count(states)[~parked]
    return _Held(readings, bridges)


# parked replicas leave the batch only if at least this many steps remain (a new batch shape
# costs a compilation, ~5-10 s for N = 200 on one core, about 10 chunks of a small batch)
DROP_MIN_STEPS = 50_000


def _park(states, which: np.ndarray):
    """Replicas ``which`` of a batched state with every disk immobile and at rest, without
    bridges (pairs of immobile disks do not act) and with the books' powers at zero (the books
    integrate power over a step from its last value, which would book work of the motion the
    parking stopped: the energy check would read it as energy created)."""
    idx = np.flatnonzero(which)
    books = states.books
    powers = {f: getattr(books, f).at[idx].set(0.0) for f in books._fields
              if f.startswith("power_")}
    changes = {"derivatives": states.derivatives.at[idx, 1:].set(0.0),
               "mobile": states.mobile.at[idx].set(False), "books": books._replace(**powers)}
    if states.bridges is not None:
        changes["bridges"] = states.bridges.at[idx].set(False)
    return states.replace(**changes)


class ObservedYields(NamedTuple):
    """Which replicas had yielded by each observation time (one run watched several times)."""

    times: np.ndarray  # (T,) observation times into the hold
    yielded: np.ndarray  # (T, B) downhill displacement beyond the runaway length by then
    # (T, B) downhill displacement of the centre of mass then (a runaway keeps the one it
    # had when it was retired)
    displacement: np.ndarray


def observed_yields(scene: Scene, particles, params: Params, times, *,
                    runaway: float = 0.5, loading: Loading = SUDDEN,
                    on_reading=None, retire: float | None = None) -> ObservedYields:
    """:func:`yields` read at several hold times from one run: the batch goes through
    ``loading`` and a hold of max(``times``), and at each time of ``times`` (into the hold)
    every replica's centre-of-mass displacement is compared with ``runaway``. Tells how a
    threshold depends on how long the tilted pile is watched (Fig. 2.14's t > 1000 against a
    quick setting's t = 40) at the cost of the longest watch alone. ``on_reading(time,
    displacement)`` is called on the host at each reading (report or save a long run's early
    readings before it ends). ``retire`` as for :func:`yields`: a replica that has run away
    is retired, and its later readings keep its displacement then."""
    times = np.sort(np.asarray(times, float))
    if times.ndim != 1 or not times.size or times[0] <= 0 or not np.all(np.isfinite(times)):
        raise InvalidInputError(f"times must be positive hold times, got {times!r}")
    retire = _retire_length(runaway, retire)
    dt = float(np.max(np.asarray(params.dt)))
    states = initial_states(scene, particles, params, batch_size=params.batch_size() or 1)
    stages = loading.stages(params, dt, float(times[-1]))
    settle = loading.settle_count()
    states = run_stages(scene, states, stages[:settle], chunk_steps=5000).state
    com0 = _com(states)
    *ramp, (hold_steps, hold_params) = stages[settle:]
    states = run_stages(scene, states, ramp, chunk_steps=5000).state
    # the hold as in Loading.stages (its first part is the ramp's last step), cut at the times
    ends = np.minimum(np.round((times + loading.last_ramp_time()) / dt).astype(int), hold_steps)
    report = None if on_reading is None else (lambda r, d: on_reading(float(times[r]), d))
    held = _hold(scene, states, hold_params, ends, com0, retire, on_reading=report)
    return ObservedYields(times, held.displacement > runaway, held.displacement)


class GridBracket(NamedTuple):
    """A threshold read off an increasing grid of loads (tilts, gravities) each run once."""

    low: float | None  # the grid value below the first that yielded (None: the first yielded)
    high: float | None  # the first grid value that yielded (None: none yielded)
    monotone: bool  # no grid value above ``high`` held


def grid_brackets(grid, yielded) -> list[GridBracket]:
    """Per row of ``yielded`` ((piles, grid values) bools, e.g. ``YieldResult.yielded`` or one
    time of ``ObservedYields.yielded`` reshaped), the bracket of its threshold on the increasing
    ``grid``: between the last value below the first one that yielded and that one. A row that
    yields at one value and holds at a larger one is reported with ``monotone=False`` (its
    bracket is still the one below the first yield)."""
    grid = np.asarray(grid, float)
    rows = np.atleast_2d(np.asarray(yielded, bool))
    if grid.ndim != 1 or rows.shape[-1] != grid.size or np.any(np.diff(grid) <= 0):
        raise InvalidInputError(f"grid must be increasing and match yielded's last axis, got "
                                f"{grid.size} values for shape {rows.shape}")
    out = []
    for row in rows:
        if not row.any():
            out.append(GridBracket(float(grid[-1]), None, True))
            continue
        first = int(np.argmax(row))
        out.append(GridBracket(float(grid[first - 1]) if first else None, float(grid[first]),
                               bool(row[first:].all())))
    return out


def _com(states) -> np.ndarray:
    """Downhill (x) centre of mass of the mobile disks of every replica (host side); NaN for a
    replica without mobile disks (a parked one)."""
    pos = np.asarray(states.position)[..., 0]
    w = np.asarray(states.mass) * np.asarray(states.mobile)
    total = np.sum(w, axis=-1)
    return np.where(total > 0, np.sum(w * pos, axis=-1) / np.where(total > 0, total, 1.0),
                    np.nan)


class Threshold(NamedTuple):
    value: float  # midpoint of the final bracket
    low: float  # largest value that held
    high: float  # smallest value that yielded
    runs: int  # number of simulations used
    history: list


def _shrink(low, high, values, yielded):
    held = values[~yielded]
    failed = values[yielded]
    new_low = max([low] + [v for v in held if not failed.size or v < failed.min()])
    new_high = min([high] + [v for v in failed if v > new_low])
    return float(new_low), float(new_high)


def bisect_thresholds(scene: Scene, particles, params: Params, name: str, low, high, *,
                      t_end: float, tolerance: float = 0.01, points: int = 3,
                      runaway: float = 0.5, loading: Loading = SUDDEN,
                      spacing: str = "linear") -> list[Threshold]:
    """Several threshold searches at once (S searches: ``params`` fields may be 1-D arrays of
    length S, ``particles`` one configuration or S of them, ``low``/``high`` scalars or length S).
    Every iteration runs S x points simulations as one vmapped program; each search's bracket
    shrinks by a factor points + 1 per iteration until its relative width is below
    ``tolerance``. ``spacing="geometric"`` places the points evenly in log (for brackets that
    span decades, such as g_c of bidisperse piles)."""
    if spacing not in ("linear", "geometric"):
        raise InvalidInputError(f"spacing must be 'linear' or 'geometric', got {spacing!r}")
    space = np.linspace if spacing == "linear" else np.geomspace
    size = params.batch_size() or 1
    seq = [particles] * size if isinstance(particles, Particles) else list(particles)
    if len(seq) != size:
        size = len(seq)
    low = np.broadcast_to(np.asarray(low, float), (size,)).copy()
    high = np.broadcast_to(np.asarray(high, float), (size,)).copy()
    runs = np.zeros(size, int)
    history = [[] for _ in range(size)]
    active = np.ones(size, bool)

    def field(v, k):
        return float(np.asarray(v)[k]) if np.ndim(v) == 1 else float(v)

    while True:
        active &= (high - low) > tolerance * 0.5 * (high + low)
        todo = np.flatnonzero(active)
        if not todo.size:
            break
        values = np.stack([space(low[k], high[k], points + 2)[1:-1] for k in todo])
        fields = {f: np.repeat([field(getattr(params, f), k) for k in todo], points)
                  for f in params._fields}
        fields[name] = values.reshape(-1)
        batch = Params(**fields)
        configs = [seq[k] for k in todo for _ in range(points)]
        res = yields(scene, configs, batch, t_end, runaway=runaway, loading=loading)
        yielded = res.yielded.reshape(len(todo), points)
        for row, k in enumerate(todo):
            runs[k] += points
            history[k].append({"values": values[row].tolist(),
                               "yielded": yielded[row].tolist(),
                               "displacement": res.displacement.reshape(len(todo), points)[
                                   row].tolist()})
            new = _shrink(low[k], high[k], values[row], yielded[row])
            if new == (low[k], high[k]):  # non-monotone outcome: stop this search
                active[k] = False
            low[k], high[k] = new
    return [Threshold(0.5 * (low[k] + high[k]), float(low[k]), float(high[k]), int(runs[k]),
                      history[k]) for k in range(size)]


def bisect_threshold(scene: Scene, particles: Particles, params: Params, name: str,
                     low: float, high: float, **kwargs) -> Threshold:
    """One threshold search; see :func:`bisect_thresholds`."""
    return bisect_thresholds(scene, particles, params, name, low, high, **kwargs)[0]


class GradientThreshold(NamedTuple):
    value: float  # the parameter value where the runaway criterion is met
    runs: int  # forward+reverse simulations used
    history: list  # (value, displacement, derivative) per iteration
    sensitivities: dict  # d(threshold)/d(other parameter) by implicit differentiation


@functools.lru_cache(maxsize=16)
def _displacement_and_gradient(scene: Scene, names: tuple[str, ...], loading: Loading,
                               dt: float, t_end: float, record_every: int):
    """The compiled value and gradient of the downhill centre-of-mass displacement at t_end
    with respect to the ``names`` parameters, kept across calls: the state and the other
    parameters are arguments, not constants of the trace, so a calibration's repeated
    threshold searches on one pile compile once (each call compiled anew before: ~50 s)."""

    def displacement(values, state, params):
        p = params.replace(**dict(zip(names, values, strict=True)))
        # exact stage lengths; each stage's record interval divides it (memory: one state
        # per interval in reverse mode)
        stages = loading.stages(p, dt, t_end)
        s = state

        def interval(steps):
            return Record(("center_of_mass",), every=math.gcd(steps, record_every) or 1)

        s, _ = _simulate_plan(scene, s, stages[:loading.settle_count()], interval)
        com0 = observables.center_of_mass(scene, s, p)[0]
        s, records = _simulate_plan(scene, s, stages[loading.settle_count():], interval)
        return records["center_of_mass"][-1, 0] - com0

    return jax.jit(jax.value_and_grad(displacement))


compile_budget.register_cache(_displacement_and_gradient.cache_clear)


def _simulate_plan(scene: Scene, state, plan, interval):
    """Run the (steps, params) stages of ``plan`` in order through :func:`simulate`; return the
    final state and the last stage's records (None for an empty plan). Consecutive stages of
    equal length run as one ``lax.scan`` over their stacked parameters, so a ramp of n stages
    is traced and compiled once, not n times (the notebook's 16-stage loading: 33 s of trace
    and compile at -O0 unrolled)."""
    records = None
    for steps, stages in itertools.groupby(plan, key=lambda stage: stage[0]):
        group = [params for _, params in stages]
        if steps <= 0:
            continue
        if len(group) == 1:
            state, records = simulate(scene, state, group[0], steps, interval(steps))
            continue
        stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]),
                                         *group)

        def stage(s, params, steps=steps):
            return simulate(scene, s, params, steps, interval(steps))

        state, stacked_records = jax.lax.scan(stage, state, stacked)
        records = jax.tree_util.tree_map(lambda r: r[-1], stacked_records)
    return state, records


def gradient_threshold(scene: Scene, particles: Particles, params: Params, name: str,
                       guess: float, *, t_end: float, runaway: float = 0.5,
                       tolerance: float = 0.01, max_iterations: int = 12,
                       sensitivity_to: tuple[str, ...] = (), record_every: int = 500,
                       bracket: tuple[float, float] | None = None,
                       loading: Loading = SUDDEN) -> GradientThreshold:
    """Threshold of ``name`` by Newton's method on the smooth criterion
    ``D(x) = downhill centre-of-mass displacement at t_end = runaway`` (the same criterion as the
    bisection). ``scene`` should use the smoothed bridge (``bridges="minimal_smooth"``) so that D
    is differentiable; derivatives come from ``jax.grad`` through :func:`wetjax.simulate`.
    Safeguarded Newton: once values on both sides of the threshold have been evaluated, a Newton
    step that leaves them (or a useless tangent) is replaced by regula falsi between them (or
    bisection where regula falsi would land within 10 % of an end);
    before that, steps are limited to a factor 2 and to ``bracket``. Stops when a step (or the
    evaluated bracket) is below ``tolerance`` relative. ``loading`` is
    applied as in :func:`yields` (inside the differentiated function).

    Caveat (measured): with the alpha = 0.5 spring the tangent dynamics blows up at contact
    onset, where dF/d(delta) diverges, so gradients through runs that make new contacts are
    useless; Hertz (alpha = 1.5) contacts give finite gradients.

    ``sensitivity_to`` names further parameters p; their threshold derivatives follow from the
    implicit function theorem on D(x*, p) = runaway: ``dx*/dp = -(dD/dp) / (dD/dx)``.
    """
    dt = float(params.dt)
    probe = params.replace(**{name: 2.0 * guess})
    state = initial_state(scene, particles, probe,
                          max_rupture_separation=float(params.rupture_separation) * 2.0)
    names = (name,) + tuple(sensitivity_to)
    compile_budget.release_if_near_limit()
    compiled = _displacement_and_gradient(scene, names, loading, dt, float(t_end),
                                          int(record_every))

    def value_and_grad(values):
        return compiled(values, state, params)

    others = [float(getattr(params, n)) for n in sensitivity_to]
    limit_lo, limit_hi = (0.0, math.inf) if bracket is None else bracket
    held: tuple[float, float] | None = None  # (x, D) of the largest value that held
    failed: tuple[float, float] | None = None  # (x, D) of the smallest value that yielded
    x = float(guess)
    history = []
    for _ in range(max_iterations):
        d, grad = value_and_grad(jnp.asarray([x] + others))
        d, grad = float(d), np.asarray(grad)
        history.append((x, d, float(grad[0])))
        held, failed = _sides(x, d, held, failed, runaway)
        nxt = _safeguarded_newton(x, d, grad[0], held, failed, runaway)
        nxt = float(np.clip(nxt, limit_lo, limit_hi))
        done = abs(nxt - x) < tolerance * abs(x) or (
            held is not None and failed is not None
            and failed[0] - held[0] < tolerance * abs(x))
        x = nxt
        if done:
            break
    d, grad = value_and_grad(jnp.asarray([x] + others))
    history.append((x, float(d), float(np.asarray(grad)[0])))
    grad = np.asarray(grad)
    sens = {n: float(-grad[1 + k] / grad[0]) for k, n in enumerate(sensitivity_to)}
    return GradientThreshold(x, len(history), history, sens)


def _sides(x: float, d: float, held, failed, runaway: float):
    """(held, failed): the (value, displacement D) of the largest value whose D stayed below
    ``runaway`` (diameters) and of the smallest that reached it, with (x, d) taken in."""
    if d < runaway and (held is None or x > held[0]):
        held = (x, d)
    if d >= runaway and (failed is None or x < failed[0]):
        failed = (x, d)
    return held, failed


def _safeguarded_newton(x: float, d: float, slope, held, failed, runaway: float):
    """The next value after x (D = d there, dD/dx = ``slope``): the Newton step on D = runaway,
    kept inside (held, failed) once both sides are known (else regula falsi or bisection
    between them), limited to a factor 2 before that."""
    newton = x - (d - runaway) / slope if np.isfinite(slope) and slope > 0 else math.nan
    if held is not None and failed is not None:
        lo, hi = held[0], failed[0]
        if not lo < newton < hi:
            # the tangent is useless (a rough or chaotic run): regula falsi on the two
            # evaluated sides
            # (bisection when it would hug an end: a step-like D)
            w = (runaway - held[1]) / max(failed[1] - held[1], 1e-300)
            newton = lo + (w if 0.1 <= w <= 0.9 else 0.5) * (hi - lo)
        nxt = newton
    elif np.isfinite(newton):
        nxt = float(np.clip(newton, 0.5 * x, 2.0 * x))
    else:
        nxt = 2.0 * x if d < runaway else 0.5 * x
    return nxt


def common_channel(piles):
    """One channel for an ensemble of prepared piles (``(particles, channel)`` pairs): the
    tallest, so that every replica of one batched program fits."""
    return tallest(c for _, c in piles)


def critical_angles(piles, *, gravity: float = 0.15, drag: float = 0.0, dt: float = 5e-4,
                    low: float = math.radians(1.0), high: float = math.radians(14.0),
                    t_end: float = 40.0, tolerance: float = 0.06, points: int = 3,
                    loading: Loading = SUDDEN,
                    repulsion: str = "nonlinear_spring") -> list[Threshold]:
    """Critical angles (radians) of dry piles, section 2.4.3: each pile of ``piles`` (from
    :func:`wetjax.protocols.sedimented_pile`) gets gravity ``gravity`` tilted by theta with
    background drag ``drag`` (thesis: g = 0.15, b = 0, the tilt applied at once); theta_c is
    the smallest tilt at which the centre of mass runs away within ``t_end``. All piles are
    searched as one batched program per bisection step (piles x ``points`` tilts)."""
    scene = Scene(common_channel(piles), repulsion=repulsion, drag=True, body_forces="gravity")
    params = Params(dt=dt, gravity=gravity, drag=drag, tilt=np.zeros(len(piles)))
    return bisect_thresholds(scene, [p for p, _ in piles], params, "tilt", low, high,
                             t_end=t_end, tolerance=tolerance, points=points, loading=loading)
