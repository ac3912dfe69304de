"""The cosine-driven isochoric box of chapter 4 as protocols.

A prepared box (:func:`wetjax.studies.protocols.isochoric_box`, Table 4.1) is driven by
``F = e_y F0 cos(2 pi x / L)`` (eq. 4.1) and classified by the order parameter Delta v_y
(eq. 4.2) with the criterion :data:`CRITERION`. The protocols:

- :func:`drive_ensemble`: seeds x amplitudes switched on from rest as one batched program
  (Figs. 4.2-4.7: the transient, Delta v_y(F0), the solidification point F_c);
- :func:`hysteresis_loop`: F0 stepped down from a fluid state until every replica is solid,
  then up until every replica is fluid (Figs. 4.24-4.25: F_s and F_f);
- :func:`dry_scene` and :func:`power_law`: the viscoelastic dry control of eq. 4.3 (Fig. 4.8).

Every function returns host arrays with their standard errors; nothing here prints or writes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ..errors import InvalidInputError
from ..model.boundaries import PeriodicBox
from ..model.parameters import Params
from ..model.scene import Scene
from ..sim.averaging import Average, Averages, Bins
from . import ramps, steady

CRITERION = steady.CRITERIA["driven_box"]
"""Fluid where |Delta v_y| > 0.05 and more than 3 standard errors from 0 (eq. 4.2)."""

SCALARS = ("delta_vy", "kinetic_energy", "rupture_rate", "bridges_per_disk",
           "stretched_bridge_fraction", "power_injected", "power_dissipated",
           "center_of_mass_velocity", "body_acceleration")
"""The global quantities every chapter-4 protocol averages (cheap: no force evaluation
beyond the bridge forces of ``stretched_bridge_fraction``)."""

DRY_SCALARS = ("delta_vy", "kinetic_energy", "power_injected", "power_dissipated",
               "center_of_mass_velocity")


def _runner():
    from ..sim import runner  # the step's modules, loaded when a protocol runs

    return runner


def steps_for(duration: float, dt: float, multiple: int = 1) -> int:
    """The number of steps of ``duration`` time units at ``dt``, rounded to a multiple."""
    if not (duration > 0 and dt > 0):
        raise InvalidInputError(f"duration and dt must be > 0, got {duration!r}, {dt!r}")
    return max(1, int(round(duration / dt / multiple))) * multiple


def box_average(dt: float, window_time: float, *, sample_time: float = 0.05, blocks: int = 5,
                quantities: Sequence[str] = SCALARS, histograms: Sequence = ()) -> Average:
    """Window averages of the driven box: samples every ``sample_time`` (time units), windows of
    ``window_time`` split into ``blocks`` blocks for the standard error, bins of width 1 along x
    centred on x = 0 and x = L/2 (eq. 4.2's bins)."""
    sample_every = max(1, int(round(sample_time / dt)))
    window = steps_for(window_time, dt, sample_every * blocks)
    return Average(tuple(quantities), sample_every=sample_every, window=window, blocks=blocks,
                   bins=Bins(axis=0, centered=True), histograms=tuple(histograms))


class LateMean(NamedTuple):
    """The mean of a scalar over the windows that start at or after ``t_from``, with the
    standard error from ``groups`` groups of consecutive windows (batch means: neighbouring
    windows of a slowly fluctuating fluid are correlated, groups of several are less so)."""

    mean: np.ndarray
    error: np.ndarray
    windows: int


def late_mean(averages: Averages, quantity: str, t_from: float, groups: int = 5) -> LateMean:
    """:class:`LateMean` of ``quantity`` (per replica for a batch; components last)."""
    if quantity not in averages.mean:
        raise InvalidInputError(f"{quantity!r} was not averaged")
    start = np.asarray(averages.time_start)
    start = start[0] if start.ndim > 1 else start
    keep = np.nonzero(start >= t_from - 1e-9)[0]
    if keep.size < groups:
        raise InvalidInputError(f"only {keep.size} windows start after t = {t_from:g}; "
                                f"{groups} groups need at least as many")
    ax = 1 if averages.batched else 0
    values = np.take(averages.mean[quantity], keep, axis=ax)
    parts = np.array_split(np.arange(keep.size), groups)
    group_means = np.stack([np.take(values, p, axis=ax).mean(axis=ax) for p in parts], ax)
    mean = values.mean(axis=ax)
    error = group_means.std(axis=ax, ddof=1) / math.sqrt(groups)
    return LateMean(mean, error, int(keep.size))


def is_fluid(mean, error, criterion: steady.Criterion = CRITERION) -> np.ndarray:
    """The criterion applied to a mean and its standard error."""
    mean, error = np.asarray(mean), np.asarray(error)
    return (np.abs(mean) > criterion.threshold) & (np.abs(mean) > criterion.z * error)


class Ensemble(NamedTuple):
    """The result of :func:`drive_ensemble`: per replica its ``seed`` (index into the prepared
    boxes) and ``amplitude``; every window's averages (the transient); the late means of
    Delta v_y with standard errors and the phase; the final batched state."""

    seed: np.ndarray
    amplitude: np.ndarray
    averages: Averages
    delta_vy: np.ndarray
    delta_vy_error: np.ndarray
    fluid: np.ndarray
    t_from: float
    state: object
    records: dict


def drive_ensemble(prepared: Sequence, amplitudes, duration: float, average: Average, *,
                   t_from: float, scene: Scene | None = None, params: Params | None = None,
                   record=None, chunk_steps: int = 20_000, progress: bool = False) -> Ensemble:
    """Switch the drive on in every prepared box (a :class:`~wetjax.studies.protocols.
    PreparedBox` each, same N) at every amplitude, as one batched program of
    ``len(prepared) * len(amplitudes)`` replicas, for ``duration`` time units; classify each
    replica by the late mean of Delta v_y over the windows that start at or after ``t_from``
    (absolute time; the drive starts at the prepared boxes' time). ``record`` (optional) is
    kept in ``records``."""
    runner = _runner()
    amplitudes = np.asarray(amplitudes, float).ravel()
    if not prepared or amplitudes.size == 0:
        raise InvalidInputError("drive_ensemble needs prepared boxes and amplitudes")
    scene = scene or prepared[0].scene
    base = params or prepared[0].params
    states = [p.state for p in prepared for _ in amplitudes]
    batch = runner.replicate(scene, states)
    seed = np.repeat(np.arange(len(prepared)), amplitudes.size)
    amp = np.tile(amplitudes, len(prepared))
    p = base.replace(drive_amplitude=amp)
    steps = steps_for(duration, float(base.dt), average.window)
    res = runner.run(scene, batch, p, steps, record, chunk_steps=chunk_steps, progress=progress,
                     average=average)
    late = late_mean(res.averages, "delta_vy", t_from)
    return Ensemble(seed, amp, res.averages, late.mean, late.error,
                    is_fluid(late.mean, late.error), t_from, res.state, dict(res.records))


def energy_records(records: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(time (T,), total energy, work injected, work dissipated) from the records of
    ``total_energy``, ``energy_injected`` and ``energy_dissipated``, the energies time-first:
    (T,) for one replica, (T, R) for a batch (whichever axis the records put time on)."""
    time = np.asarray(records["time"])
    e, w_in, w_out = (np.asarray(records[k]) for k in
                      ("total_energy", "energy_injected", "energy_dissipated"))
    t = time if time.ndim == 1 else time[0]
    ax = 0 if e.ndim == 1 or e.shape[0] == t.size else 1
    return (t, *(np.moveaxis(x, ax, 0) for x in (e, w_in, w_out)))


def books_residual(records: dict, t_from: float) -> np.ndarray:
    """App. B's check from recorded ``total_energy``, ``energy_injected`` and
    ``energy_dissipated``: the largest |E(t) - E(t_a) - (W_in - W_out)(t_a..t)| over the records
    from t_a = the first record at or after ``t_from``, relative to the work injected from t_a
    to the last record (per replica). Zero up to integration error: the books count every
    joule the drive puts in and drag, damping and ruptures take out."""
    t, e, w_in, w_out = energy_records(records)
    late = np.nonzero(t >= t_from - 1e-9)[0]
    if late.size < 2:
        raise InvalidInputError(f"fewer than 2 records after t = {t_from:g}")
    a = late[0]
    stored = e[late] - e[a]
    books = (w_in[late] - w_in[a]) - (w_out[late] - w_out[a])
    injected = w_in[late[-1]] - w_in[a]
    return np.max(np.abs(stored - books), axis=0) / np.abs(injected)


Bracket = ramps.Bracket


def solidification_bracket(amplitude, fluid) -> Bracket:
    """F_c from switched-on runs: between the largest amplitude at which every replica froze
    and the smallest at which every replica (and every replica at larger amplitudes) stayed
    fluid. Refused where the amplitudes do not bracket the transition."""
    amplitude = np.asarray(amplitude, float)
    fluid = np.asarray(fluid, bool)
    values = np.unique(amplitude)
    all_fluid = np.array([fluid[amplitude == v].all() for v in values])
    all_solid = np.array([(~fluid[amplitude == v]).all() for v in values])
    fluid_from = [k for k in range(values.size) if all_fluid[k:].all()]
    if not fluid_from or not all_solid.any():
        raise InvalidInputError("the amplitudes do not bracket the transition (need a value "
                                "where every replica is solid and one where every replica "
                                "is fluid)")
    high = values[fluid_from[0]]
    solid = values[all_solid & (values < high)]
    if not solid.size:
        raise InvalidInputError("no all-solid amplitude lies below the all-fluid ones")
    return Bracket(float(solid.max()), float(high))


class Loop(NamedTuple):
    """A hysteresis loop (:func:`hysteresis_loop`): the down and up ramps and, per replica,
    the brackets of solidification (``solidify``) and fluidization (``fluidize``)."""

    down: ramps.RampResult
    up: ramps.RampResult | None
    solidify: list
    fluidize: list


def hysteresis_loop(scene: Scene, state, params: Params, down_values, dwell_steps: int,
                    average: Average, *, up_step: float | None = None,
                    up_factor: float | None = None, up_plateaus: int = 30,
                    chunk_steps: int = 20_000, progress: bool = False, on_plateau=None) -> Loop:
    """Figs. 4.24-4.25: from a (fluid) state step F0 through ``down_values`` (plateaus, or
    (plateaus, replicas) for one column per replica) until every replica is solid, then from
    that state up from the last value, by ``up_step`` (added) or ``up_factor`` (multiplied),
    at most ``up_plateaus`` plateaus, until every replica is fluid (:func:`ramps.loop`). Each
    plateau lasts ``dwell_steps``; its phase is :data:`CRITERION` on its last window of
    ``average``. A batched state runs several seeds (or several S_c) side by side.
    ``on_plateau(leg, k, partial)`` sees every plateau (``leg``: "down" or "up";
    ``partial.state`` its end state)."""
    if (up_step is None) == (up_factor is None):
        raise InvalidInputError("give exactly one of up_step and up_factor")
    if up_factor is not None and not up_factor > 1:
        raise InvalidInputError(f"up_factor must be > 1, got {up_factor!r}")
    if up_step is not None and not up_step > 0:
        raise InvalidInputError(f"up_step must be > 0, got {up_step!r}")

    def up_values(last):
        k = np.arange(1, up_plateaus + 1).reshape((-1,) + (1,) * last.ndim)
        return last * up_factor**k if up_factor is not None else last + up_step * k

    names = {"first": "down", "back": "up"}
    hook = None if on_plateau is None else (
        lambda leg, k, partial: on_plateau(names[leg], k, partial))
    res = ramps.loop(scene, state, params, "drive_amplitude", down_values, up_values,
                     dwell_steps, average, CRITERION, first_to_fluid=False,
                     chunk_steps=chunk_steps, progress=progress, on_plateau=hook)
    return Loop(res.first, res.back, res.first_flip, res.back_flip)


def ramp_until(scene: Scene, state, params: Params, values, dwell_steps: int,
               average: Average, *, fluid: bool, chunk_steps: int = 20_000,
               progress: bool = False, on_plateau=None) -> ramps.RampResult:
    """A ramp of F0 through ``values`` that stops once every replica has reached the phase
    ``fluid`` (:func:`ramps.ramp_until` with the box's criterion)."""
    return ramps.ramp_until(scene, state, params, "drive_amplitude", values, dwell_steps,
                            average, CRITERION, fluid=fluid, chunk_steps=chunk_steps,
                            progress=progress, on_plateau=on_plateau)


first_flips = ramps.first_flips


def unbatch(state) -> list:
    """The replicas of a batched state, each an unbatched state (for :func:`jump_test`)."""
    import jax

    if not state.batched:
        return [state]
    n = int(np.asarray(state.time).shape[0])
    return [jax.tree_util.tree_map(lambda x, k=k: x[k], state) for k in range(n)]


def fluidization_bracket(amplitude, fluid) -> Bracket | None:
    """One start's fluidization from jumps: between the largest amplitude that stayed solid
    below the smallest from which every larger amplitude melted, and that amplitude; None where
    the amplitudes do not bracket it (all solid, all fluid, or no solid one below)."""
    amplitude, fluid = np.asarray(amplitude, float), np.asarray(fluid, bool)
    order = np.argsort(amplitude)
    amplitude, fluid = amplitude[order], fluid[order]
    melted_from = [k for k in range(amplitude.size) if fluid[k:].all()]
    if not melted_from or melted_from[0] == 0:
        return None
    return Bracket(float(amplitude[melted_from[0] - 1]), float(amplitude[melted_from[0]]))


class JumpTest(NamedTuple):
    """Sudden jumps of F0 from solid states (:func:`jump_test`): ``fluid`` (starts, amplitudes)
    on the last window, ``delta_vy`` the same window's order parameter, ``ruptures`` per disk
    over the dwell, ``brackets`` per start (:func:`fluidization_bracket`)."""

    amplitudes: np.ndarray
    fluid: np.ndarray
    delta_vy: np.ndarray
    ruptures: np.ndarray
    brackets: list
    averages: Averages


def jump_test(scene: Scene, solid_states, params: Params, amplitudes, dwell_steps: int,
              average: Average, *, chunk_steps: int = 20_000, progress: bool = False) -> JumpTest:
    """The solid-to-fluid transition without a ramp: every solid start (a batched state, one
    replica per start, e.g. the end of a down ramp) jumped at once to every amplitude, all as one
    batched program of ``dwell_steps``; classified by :data:`CRITERION` on the last window.

    Why: with b = 0 nothing damps the solid's elastic response, so the work a sudden load step
    puts in stays as vibration that can break bridges a slow ramp to the same load never does.
    Comparing jumps with ramps of several step sizes shows whether F_f is a property of the
    solid or of the protocol (Fig. 4.24's steps were 2e-4, then 1e-3)."""
    from ..sim import runner

    starts = unbatch(solid_states)
    amplitudes = np.asarray(amplitudes, float).ravel()
    if amplitudes.size < 1 or not np.all(np.isfinite(amplitudes)) or np.any(amplitudes < 0):
        raise InvalidInputError(f"jump amplitudes must be finite and >= 0, got {amplitudes}")
    batch = runner.replicate(scene, [s for s in starts for _ in amplitudes])
    values = np.tile(amplitudes, len(starts))
    p = params.replace(drive_amplitude=values)
    res = runner.run(scene, batch, p, dwell_steps, average=average, chunk_steps=chunk_steps,
                     progress=progress)
    a = res.averages
    fluid = steady.phase(a, CRITERION).reshape(len(starts), amplitudes.size)
    dvy = np.asarray(a.mean["delta_vy"])[..., -1].reshape(fluid.shape)
    n = int(np.asarray(batch.mobile).sum(axis=-1)[0])
    broken = (np.asarray(res.state.books.bridges_ruptured, float)
              - np.asarray(batch.books.bridges_ruptured, float))
    ruptures = (broken / n).reshape(fluid.shape)
    return JumpTest(amplitudes, fluid, dvy, ruptures,
                    [fluidization_bracket(amplitudes, f) for f in fluid], a)


def step_ramps(scene: Scene, solid_states, params: Params, solid_at, step_sizes,
               plateaus: int, dwell_steps: int, average: Average, *,
               chunk_steps: int = 20_000, progress: bool = False, on_plateau=None):
    """Up ramps from solid starts in steps of each size, all as one batched program (replicas:
    starts x step sizes, F0 = solid_at + step * k on plateau k = 1..plateaus) until every
    replica is fluid. Returns (RampResult, brackets per (start, step) -- None where it never
    melted)."""
    from ..sim import runner

    starts = unbatch(solid_states)
    steps = np.asarray(step_sizes, float).ravel()
    solid_at = np.broadcast_to(np.asarray(solid_at, float), (len(starts),))
    if steps.size < 1 or np.any(~(steps > 0)):
        raise InvalidInputError(f"step sizes must be > 0, got {steps}")
    batch = runner.replicate(scene, [s for s in starts for _ in steps])
    start = np.repeat(solid_at, steps.size)
    k = np.arange(1, plateaus + 1)[:, None]
    values = start[None, :] + np.tile(steps, len(starts))[None, :] * k
    up = ramp_until(scene, batch, params, values, dwell_steps, average, fluid=True,
                    chunk_steps=chunk_steps, progress=progress, on_plateau=on_plateau)
    flips = first_flips(up, to_fluid=True, before=start)
    return up, [flips[i * steps.size:(i + 1) * steps.size] for i in range(len(starts))]


def bridged_pairs(state) -> np.ndarray:
    """The bridges of an unbatched state as (k, 2) disk indices i < j (stretched ones
    included), for :func:`quasistatic_fluidization`."""
    if state.batched:
        raise InvalidInputError("bridged_pairs takes an unbatched state (see unbatch)")
    if state.bridges is None:
        return np.zeros((0, 2), int)
    idx = np.asarray(state.neighbors.idx)
    mask = np.asarray(state.bridges, bool) & (idx < state.n)
    i = np.repeat(np.arange(idx.shape[0])[:, None], idx.shape[1], 1)[mask]
    j = idx[mask]
    return np.unique(np.sort(np.stack([i, j], 1), axis=1), axis=0)


class QuasiStaticYield(NamedTuple):
    """The quasi-static yield of one frozen solid at several S_c (:func:`quasistatic_yield`):
    per S_c the threshold F0, its mechanism ("fold": no bridge at S_c ends the branch, S_c does
    not enter; "rupture": a bridge reaching S_c does), the implicit d ln F / d ln S_c and the
    bridges broken on the way; ``secant`` the slope of ln F against ln S_c over the S_c given
    (None for one S_c)."""

    rupture_separations: np.ndarray
    thresholds: np.ndarray
    brackets: list
    mechanisms: list
    log_slopes: np.ndarray
    ruptures: np.ndarray
    secant: float | None
    results: list


def quasistatic_yield(scene: Scene, solid, params: Params, rupture_separations, *,
                      start: float, growth: float = 1.1, maximum: float | None = None,
                      tolerance: float = 1e-4) -> QuasiStaticYield:
    """Claim 8's gradient route: a frozen solid -- an unbatched state, or (Particles, bridged
    pairs) -- loaded infinitely slowly by the cosine drive (:func:`wetjax.studies.statics.
    quasistatic_threshold` with ``load="cosine_drive"``), bridge set and structure as the
    dynamics left them, for each S_c. The non-linear spring's infinite stiffness at contact
    onset is regularised below an overlap of 1e-6 (``Spring(alpha, onset=1e-6)``), which leaves
    forces at the solid's overlaps (~1e-5 under f_LB) unchanged."""
    import dataclasses

    from ..model.particles import Particles
    from . import statics

    if isinstance(solid, tuple):
        particles, pairs = solid
    else:
        if solid.batched:
            raise InvalidInputError("quasistatic_yield takes an unbatched state (see unbatch)")
        particles = Particles(np.asarray(solid.position), np.asarray(solid.radius),
                              np.asarray(solid.species), np.asarray(solid.mobile), None)
        pairs = bridged_pairs(solid)
    law = scene.repulsion
    law = law.regularized()
    static_scene = dataclasses.replace(scene, repulsion=law, damping=False)
    scs = np.asarray(rupture_separations, float).ravel()
    results = []
    for sc in scs:
        results.append(statics.quasistatic_threshold(
            static_scene, particles, params.replace(rupture_separation=float(sc)),
            load="cosine_drive", start=start, growth=growth, maximum=maximum,
            tolerance=tolerance, bridged_pairs=pairs))
    f = np.array([r.value for r in results])
    slopes = np.array([sc / r.value * r.dload_dSc for sc, r in zip(scs, results, strict=True)])
    secant = (float(np.polyfit(np.log(scs), np.log(f), 1)[0]) if scs.size > 1 else None)
    return QuasiStaticYield(scs, f, [Bracket(r.low, r.high) for r in results],
                            [r.mechanism for r in results], slopes,
                            np.array([r.ruptures for r in results]), secant, results)


def dry_scene(width: float, dtype: str = "float64") -> Scene:
    """The dry viscoelastic control of section 4.2.3: non-linear spring plus the normal
    damping of eq. 4.3 on overlapping pairs (``Params.damping`` = 1 is the thesis's
    coefficient), no bridges, the cosine drive."""
    return Scene(PeriodicBox(float(width)), repulsion="nonlinear_spring", bridges=None,
                 damping=True, body_forces=("cosine_drive",), dtype=dtype)


def dry_states(prepared: Sequence, scene: Scene, params: Params, copies: int):
    """A batch of dry states from the prepared (wet) boxes' positions at rest: each box
    ``copies`` times, in the order of :func:`drive_ensemble`."""
    from ..model.particles import Particles

    runner = _runner()
    particles = []
    for p in prepared:
        s = p.state
        particles += [Particles(np.asarray(s.position), np.asarray(s.radius),
                                np.asarray(s.species), np.asarray(s.mobile), None)] * copies
    return runner.initial_states(scene, particles, params)


class InverseSizeFit(NamedTuple):
    """Table 4.3's fit of a threshold against the box size: ``F = slope / L`` (the thesis's
    "linear fit" in 1/L, no intercept), and ``F = slope_free / L + intercept``, whose intercept
    says whether F L is constant. Weighted least squares in F; standard errors scaled by the
    residual scatter where it exceeds the errors (as :func:`power_law`); ``slope_unweighted``
    is the same fit with equal weights (the thesis does not say which it used); ``points``
    counts every (L, seed) value, ``sizes`` the distinct L (the intercept needs >= 3)."""

    slope: float
    slope_error: float
    chi2_per_dof: float
    slope_unweighted: float
    slope_free: float | None
    slope_free_error: float | None
    intercept: float | None
    intercept_error: float | None
    points: int
    sizes: int


def inverse_size_fit(size, threshold, threshold_error) -> InverseSizeFit:
    """Fit :class:`InverseSizeFit` to thresholds F (force units) measured at box sizes L
    (lengths), each with its error (a bracket's half-width)."""
    L = np.asarray(size, float).ravel()
    f = np.asarray(threshold, float).ravel()
    sigma = np.asarray(threshold_error, float).ravel()
    if L.size < 2 or np.any(L <= 0) or np.any(sigma <= 0) or len(set(L.tolist())) < 2:
        raise InvalidInputError("a fit in 1/L needs >= 2 sizes L > 0 with errors > 0")
    x, w = 1.0 / L, 1.0 / sigma**2
    slope = float(np.sum(w * x * f) / np.sum(w * x * x))
    chi2 = float(np.sum(w * (f - slope * x) ** 2)) / max(L.size - 1, 1)
    slope_error = float(math.sqrt(max(chi2, 1.0) / np.sum(w * x * x)))
    free = (None,) * 4
    sizes = len(set(L.tolist()))
    if sizes >= 3:
        a = np.stack([x, np.ones_like(x)], 1)
        cov = np.linalg.inv(a.T @ (w[:, None] * a))
        coef = cov @ (a.T @ (w * f))
        chi2_free = float(np.sum(w * (f - a @ coef) ** 2)) / max(L.size - 2, 1)
        cov = cov * max(chi2_free, 1.0)
        free = (float(coef[0]), float(math.sqrt(cov[0, 0])), float(coef[1]),
                float(math.sqrt(cov[1, 1])))
    unweighted = float(np.sum(x * f) / np.sum(x * x))
    return InverseSizeFit(slope, slope_error, chi2, unweighted, *free, int(L.size), sizes)


class PowerLaw(NamedTuple):
    """``y = prefactor * x**exponent``, fitted in log-log space by weighted least squares, with
    standard errors (scaled by the residual scatter where it exceeds the errors) and the number
    of points."""

    exponent: float
    exponent_error: float
    prefactor: float
    prefactor_error: float
    points: int


def power_law(x, y, y_error=None) -> PowerLaw:
    """Fit :class:`PowerLaw` to positive ``y`` (errors propagate as y_error / y)."""
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if x.size < 3 or np.any(x <= 0) or np.any(y <= 0):
        raise InvalidInputError("a power law needs >= 3 points with x > 0 and y > 0")
    e = np.ones_like(y) if y_error is None else np.maximum(np.asarray(y_error, float).ravel()
                                                           / y, 1e-12)
    lx, ly, w = np.log(x), np.log(y), 1.0 / e**2
    a = np.stack([np.ones_like(lx), lx], 1)
    cov = np.linalg.inv(a.T @ (w[:, None] * a))
    coef = cov @ (a.T @ (w * ly))
    resid = ly - a @ coef
    chi2 = float(np.sum(w * resid**2)) / max(x.size - 2, 1)
    cov = cov * (max(chi2, 1.0) if y_error is not None else chi2)
    pref = math.exp(coef[0])
    return PowerLaw(float(coef[1]), float(math.sqrt(cov[1, 1])), pref,
                    pref * float(math.sqrt(cov[0, 0])), int(x.size))


class SeedSpread(NamedTuple):
    """Where a reference value (the thesis's threshold, measured once) lies in the spread of
    thresholds measured over seeds, with ln F taken as normal over the seeds (thresholds are
    positive and their seed spread is multiplicative). ``z``: the reference's distance from the
    mean of ln F in sample standard deviations; ``p_below``: the probability that one more seed
    gives a value at or below the reference (the predictive Student-t with n - 1 degrees of
    freedom and scale ``sd_log sqrt(1 + 1/n)``); ``at_or_below``: how many seeds did."""

    n: int
    mean_log: float
    sd_log: float
    z: float
    p_below: float
    at_or_below: int


def seed_spread(values, reference: float) -> SeedSpread:
    """:class:`SeedSpread` of ``reference`` among ``values`` (>= 3 positive thresholds)."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 1 or v.size < 3 or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise InvalidInputError(f"seed_spread needs >= 3 positive finite values, got {values!r}")
    if not (math.isfinite(reference) and reference > 0):
        raise InvalidInputError(f"seed_spread: the reference must be positive, got {reference!r}")
    logs = np.log(v)
    mean, sd = float(logs.mean()), float(logs.std(ddof=1))
    if sd == 0.0:
        raise InvalidInputError("seed_spread: the values do not spread (all equal)")
    ref = math.log(reference)
    t = (ref - mean) / (sd * math.sqrt(1.0 + 1.0 / v.size))
    return SeedSpread(int(v.size), mean, sd, (ref - mean) / sd,
                      _student_t_cdf(t, v.size - 1), int(np.sum(v <= reference)))


def _student_t_cdf(t: float, dof: int) -> float:
    """The Student-t distribution function, by the regularised incomplete beta function."""
    from jax.scipy.special import betainc

    tail = 0.5 * float(betainc(0.5 * dof, 0.5, dof / (dof + t * t)))
    return tail if t < 0 else 1.0 - tail


class StressClasses(NamedTuple):
    """A profile averaged over the bins whose solid-state shear stress, relative to its
    amplitude, ``|sin(2 pi x / L)|`` (eq. 4.6), falls in each class ``[edges[k], edges[k+1])``:
    at a fixed F0 L every box size has the same stress in a class, so a local rheology gives
    every L the same class means. ``error`` from the bins' errors (taken independent);
    ``bins`` counts the bins in each class."""

    edges: tuple[float, ...]
    mean: np.ndarray
    error: np.ndarray
    bins: np.ndarray


def by_local_stress(centers, width: float, values, errors=None,
                    edges: Sequence[float] = (0.0, 0.3, 0.7, 1.0001)) -> StressClasses:
    """:class:`StressClasses` of a per-bin profile ``values`` (bins centred at ``centers``
    along x in a box of ``width`` L)."""
    x = np.asarray(centers, dtype=float)
    v = np.asarray(values, dtype=float)
    e = np.zeros_like(v) if errors is None else np.asarray(errors, dtype=float)
    if v.shape != x.shape or e.shape != x.shape:
        raise InvalidInputError(f"by_local_stress: {v.shape} values and {e.shape} errors for "
                                f"{x.shape} bins")
    if not (math.isfinite(width) and width > 0):
        raise InvalidInputError(f"by_local_stress: the box width must be positive, got {width}")
    stress = np.abs(np.sin(2.0 * np.pi * x / width))
    means, errs, counts = [], [], []
    for low, high in zip(edges[:-1], edges[1:], strict=True):
        inside = (stress >= low) & (stress < high)
        k = int(inside.sum())
        counts.append(k)
        means.append(float(v[inside].mean()) if k else math.nan)
        errs.append(float(math.sqrt(np.sum(e[inside] ** 2)) / k) if k else math.nan)
    return StressClasses(tuple(float(b) for b in edges), np.array(means), np.array(errs),
                         np.array(counts))
