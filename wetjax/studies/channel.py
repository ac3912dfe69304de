"""The inclined channel of chapter 3 as protocols.

A bidisperse wet pile sedimented as in Table 2.1 on a floor of immobilized disks
(:func:`wetjax.studies.protocols.sedimented_pile` with ``top_wall``) flows down the channel
under tilted gravity with b = 0. :func:`flow` runs it from rest and returns window averages
with the channel's books: the downhill momentum (how much of the weight's downhill pull the
floor takes, ``floor_share``) and the energy (injected against dissipated power).
:func:`balance_needed` is the energy balance a steady state must satisfy, eq. 3.1's rupture
rate f_R / N = m g sin(theta) <v_x> / (f_LB S_c) when ruptures are the only sink.

Every function returns host arrays; nothing here prints or writes.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import jax.numpy as jnp
import numpy as np

from ..errors import InvalidInputError
from ..model import bridges as bridge_ops
from ..model.boundaries import Boundary, Channel
from ..model.parameters import Params
from ..model.particles import Particles
from ..model.scene import Scene
from ..sim.averaging import Average
from .driven_box import steps_for

if TYPE_CHECKING:  # the engine loads with the first run, not with this module
    from ..sim.state import SimState

QUANTITIES = ("downhill_velocity", "kinetic_energy", "granular_temperature", "power_injected",
              "power_dissipated", "rupture_rate", "bridges_per_disk", "floor_force",
              "deep_contact_fraction", "disks_outside")
"""The global quantities of a channel flow (no profile: one scatter-free sample).
``deep_contact_fraction`` counts the touching pairs beyond half overlap (a soft law's barrier
being crossed), ``disks_outside`` the mobile disks below the floor or above the top wall."""

PROFILES = ("profile_velocity", "profile_area_fraction", "profile_temperature",
            "profile_bridges", "profile_stress", "stress", "stress_kinetic", "stress_static")
"""The extra quantities of a profiled flow (Figs. 3.2-3.10): drift, area fraction, T_G and
bridges along y, the stress profile and the channel's mean stress (kinetic, static, total)."""


def _runner():
    from ..sim import runner  # the step's modules, loaded when a protocol runs

    return runner


def scene(channel: Channel, *, repulsion: str = "nonlinear_spring", damping: bool = False,
          drag: bool = False, dtype: str = "float64") -> Scene:
    """The chapter-3 scene: wet (minimal bridges), tilted gravity, no drag (b = 0 in the flow,
    Table 2.1); ``damping`` adds eq. 4.3's viscous normal force, ``drag`` a uniform linear drag
    -b v on every disk (``Params.drag``: eq. 3.14's friction made explicit); both are controls,
    not the thesis's model."""
    if not isinstance(channel, Boundary) or channel.periodic_y or channel.top_wall is None:
        raise InvalidInputError("the chapter-3 channel needs a wetjax.Channel (a boundary open "
                                "in y) with a top wall")
    return Scene(channel, repulsion=repulsion, bridges="minimal", damping=damping, drag=drag,
                 body_forces=("gravity",), dtype=dtype)


class Flow(NamedTuple):
    """Window averages of one channel flow from rest. ``time``: window ends; per window the
    means (``mean[q]``, per disk for energies and powers) and standard errors; ``floor_share``:
    the floor's downhill force over the weight's downhill component (1 in a steady state);
    ``acceleration``: d<v_x>/dt between windows over g sin(theta); ``outside``: mobile disks
    below the floor (y < 0) or above the top wall at the end."""

    time: np.ndarray
    mean: dict
    error: dict
    floor_share: np.ndarray
    acceleration: np.ndarray
    ruptures_per_disk: float
    outside: int
    wall_s: float


def flow(scene: Scene, particles: Particles, params: Params, duration: float, *,
         window_time: float = 10.0, sample_time: float = 5e-3, blocks: int = 5,
         ramp_time: float = 0.0, ramp_plateaus: int = 10, progress: bool = False,
         extra: tuple[str, ...] = (), start=None, on_chunk=None) -> Flow:
    """Tilt the resting pile at t = 0 (``params``: gravity, tilt, dt) and run ``duration``,
    averaging :data:`QUANTITIES` and the ``extra`` averaging quantities (profiles along y in
    bins of one mean diameter, the stress of eq. 1.2 over the channel: :data:`PROFILES`)
    over windows of ``window_time``. With ``ramp_time`` > 0 the
    tilt is first stepped up in ``ramp_plateaus`` equal steps over ``ramp_time`` (Table 2.1's
    "inclination" done gradually), and the averaged run starts at the full tilt.

    ``start``: a state of the same scene to continue from instead of the resting pile (a flow
    prepared under other parameters, e.g. the Leidenfrost state's quench in g); no ramp then.
    ``on_chunk(state, records)`` is passed to :func:`wetjax.run` (snapshots hook in here)."""
    import time as _time

    if params.tilt <= 0 or params.gravity <= 0:
        raise InvalidInputError("a channel flow needs gravity > 0 and tilt > 0")
    if ramp_time < 0 or ramp_plateaus < 1:
        raise InvalidInputError("ramp_time must be >= 0 and ramp_plateaus >= 1")
    if start is not None and ramp_time > 0:
        raise InvalidInputError("a flow continued from a state has no tilt ramp")
    run = _runner()
    from ..sim import stages  # loaded with the runner, when a flow runs

    window = steps_for(window_time, params.dt)
    sample = max(1, int(round(sample_time / params.dt)))
    window = max(sample * blocks, window - window % (sample * blocks))
    average = Average(QUANTITIES + tuple(q for q in extra if q not in QUANTITIES),
                      sample_every=sample, window=window, blocks=blocks)
    steps = steps_for(duration, params.dt, window)
    state = run.initial_state(scene, particles, params) if start is None else start
    t0 = _time.perf_counter()
    plan = []
    if ramp_time > 0:
        plateau = steps_for(ramp_time / ramp_plateaus, params.dt)
        plan = [stages.Stage(plateau, params.replace(tilt=params.tilt * k / ramp_plateaus))
                for k in range(1, ramp_plateaus + 1)]
    plan.append(stages.Stage(steps, params, average))

    class Measured(stages.StageHooks):  # on_chunk sees the averaged run's chunks
        def chunk_done(self, index, state, records, averager):
            return (index == len(plan) - 1 and on_chunk is not None
                    and bool(on_chunk(state, records)))

    res = stages.run_stages(scene, state, plan, progress=progress, hooks=Measured())
    wall_s = _time.perf_counter() - t0
    a = res.averages
    mobile = np.asarray(particles.mobile)
    n = int(mobile.sum())
    mass = float(np.sum(np.pi * np.asarray(particles.radius)[mobile] ** 2))
    per_disk = ("kinetic_energy", "power_injected", "power_dissipated")
    mean = {q: np.asarray(a.mean[q]) / (n if q in per_disk else 1) for q in a.mean}
    error = {q: np.asarray(a.error[q]) / (n if q in per_disk else 1) for q in a.error}
    downhill = mass * params.gravity * math.sin(params.tilt)
    width = scene.boundary.width
    floor_share = -mean["floor_force"][:, 0] * width / downhill
    v = mean["downhill_velocity"]
    dt_window = window * params.dt
    acceleration = np.diff(v) / dt_window / (params.gravity * math.sin(params.tilt))
    y = np.asarray(res.state.position)[mobile, 1]
    outside = int(np.sum(y < 0) + np.sum(y > float(scene.boundary.wall_height(params))))
    return Flow(np.asarray(a.time_end), mean, error, floor_share, acceleration,
                float(res.state.books.bridges_ruptured) / n, outside, wall_s)


def balance_needed(mass: float, gravity: float, tilt: float, downhill_velocity,
                   capillary_force: float = 1.0, rupture_separation: float = 0.01):
    """Ruptures per disk per unit time that balance the injected power of a flow at mean
    downhill velocity <v_x> when bridge ruptures are the only sink (b = 0, elastic
    repulsion): f_R / N = m g sin(theta) <v_x> / (f_LB S_c) (the power balance of App. B with
    eq. 3.1's rupture frequency). ``mass``: the mean disk mass."""
    return (mass * gravity * math.sin(tilt) * np.asarray(downhill_velocity)
            / (capillary_force * rupture_separation))


def heterogeneity(area_fraction, height: float, *, bin_size: float = 1.0,
                  margin: float = 2.0) -> np.ndarray:
    """Eq. 3.6's order parameter Delta rho = rho_> - rho_<: the densest minus the most dilute
    layer of an area-fraction profile along y (bins of ``bin_size`` from y = 0, the last axis
    of ``area_fraction``; one profile or one per window). Only the bulk counts, bins whose
    centres lie more than ``margin`` diameters from the floor (y = 0) and the top wall
    (``height``): the layering at a wall is not the flow's heterogeneity."""
    phi = np.asarray(area_fraction, float)
    y = (np.arange(phi.shape[-1]) + 0.5) * bin_size
    bulk = (y > margin) & (y < height - margin)
    if bulk.sum() < 2:
        raise InvalidInputError(f"a channel of height {height:g} has fewer than two bulk bins")
    return np.nanmax(phi[..., bulk], -1) - np.nanmin(phi[..., bulk], -1)


class Switching(NamedTuple):
    """Two-state switching of a series (the Leidenfrost plug, Figs. 3.19-3.20) with hysteresis:
    the series is "high" after it rises above ``high`` and "low" after it falls below ``low``.
    ``switches``: the times it changed state; ``dwell_times``: the whole stays between them;
    ``dwell_cv``: their coefficient of variation (about 1 for random, memoryless switching,
    near 0 for an oscillation with a period); ``high_fraction``: the share of the time high."""

    low: float
    high: float
    switches: np.ndarray
    dwell_times: np.ndarray
    dwell_cv: float
    high_fraction: float


def switching(time, series, *, low: float, high: float) -> Switching:
    """The :class:`Switching` of ``series`` sampled at ``time`` between thresholds
    ``low < high``; samples before the series first leaves the band are not assigned."""
    t, x = np.asarray(time, float), np.asarray(series, float)
    if not low < high:
        raise InvalidInputError("switching needs low < high")
    state, switches, high_time, assigned = None, [], 0.0, 0.0
    for k in range(len(x)):
        new = True if x[k] > high else False if x[k] < low else state
        if state is not None and new != state:
            switches.append(t[k])
        state = new
        if state is not None and k > 0:
            assigned += t[k] - t[k - 1]
            high_time += (t[k] - t[k - 1]) if state else 0.0
    switches = np.asarray(switches)
    dwell = np.diff(switches)
    cv = float(np.std(dwell, ddof=1) / np.mean(dwell)) if len(dwell) > 1 else float("nan")
    return Switching(low, high, switches, dwell, cv,
                     high_time / assigned if assigned else float("nan"))


class Floor(NamedTuple):
    """The immobilized floor of a channel: how many disks, the largest surface gap between
    neighbours along x (a small disk, diameter ~0.83, slips through a gap near its size when
    fast), and the mean height of the floor disks' tops."""

    disks: int
    largest_gap: float
    mean_top: float


def floor(particles: Particles, width: float) -> Floor:
    """The :class:`Floor` of ``particles`` (immobile disks) in a channel of ``width``."""
    mobile = np.asarray(particles.mobile)
    pos = np.asarray(particles.position)[~mobile]
    rad = np.asarray(particles.radius)[~mobile]
    if not len(pos):
        raise InvalidInputError("the channel has no immobilized floor disks")
    order = np.argsort(np.mod(pos[:, 0], width))
    x, y, r = np.mod(pos[order, 0], width), pos[order, 1], rad[order]
    dx = np.diff(np.append(x, x[0] + width))
    dy = np.diff(np.append(y, y[0]))
    gaps = np.hypot(dx, dy) - r - np.roll(r, -1)
    return Floor(len(pos), float(np.max(gaps)), float(np.mean(y + r)))


class BridgeCensus(NamedTuple):
    """The capillary bridges of one state, each pair counted once: ``total`` and ``to_floor``
    (between a mobile disk and an immobilized floor disk: the bridges that hold a resting wet
    pile to its floor; a wet pile yields in its deepest layer, section 2.2)."""

    total: int
    to_floor: int


def bridge_census(state: SimState) -> BridgeCensus:
    """The :class:`BridgeCensus` of a wet scene's ``state``."""
    if state.bridges is None:
        raise InvalidInputError("bridge_census needs a wet state (the scene has no bridges)")
    mask = jnp.asarray(state.bridges) & (state.neighbors.idx < len(state.mobile))
    return BridgeCensus(int(bridge_ops.count(mask)),
                        int(bridge_ops.to_immobile(mask, state.neighbors.idx, state.mobile)))


def thicker_floor(particles: Particles, depth: float) -> Particles:
    """The same configuration with every disk whose bottom is below ``depth`` immobilized (a
    rougher, two-layer floor: a control for the floor's role, not the thesis's floor)."""
    pos = np.asarray(particles.position)
    rad = np.asarray(particles.radius)
    mobile = np.asarray(particles.mobile) & ~(pos[:, 1] - rad < depth)
    return particles._replace(mobile=mobile)



class Closure(NamedTuple):
    """How well the energy books close over a run: ``gap_rate`` is the growth rate of
    (E - E_0) - (W_injected - W_dissipated) per mobile disk (E = kinetic + pair + bridge + wall
    energy; App. B's balance, which holds exactly for the model), the mean of its increments
    between ``points`` records, with their standard error ``gap_error``; ``dissipated_rate`` and
    ``injected_rate`` (per disk and unit time) give its scale. A gap the size of the
    dissipation makes a heating that no physical sink balances: integration or wall error."""

    gap_rate: float
    gap_error: float
    injected_rate: float
    dissipated_rate: float
    ruptures_rate: float
    kinetic_energy_start: float
    kinetic_energy_end: float
    points: int
    wall_s: float


def books_closure(scene: Scene, particles: Particles, params: Params, duration: float, *,
                  records: int = 20) -> Closure:
    """Run ``particles`` (with their velocities: a hot start) for ``duration`` and measure
    the energy books' :class:`Closure`."""
    import time as _time

    if records < 3:
        raise InvalidInputError("books_closure needs records >= 3 for a slope and its error")
    run = _runner()
    from ..sim.recording import Record

    steps = steps_for(duration, params.dt)
    every = max(1, steps // records)
    state = run.initial_state(scene, particles, params)
    record = Record(("total_energy", "energy_injected", "energy_dissipated", "kinetic_energy",
                     "bridges_ruptured"), every=every)
    t0 = _time.perf_counter()
    res = run.run(scene, state, params, every * records, record, chunk_steps=every)
    wall_s = _time.perf_counter() - t0
    r = {k: np.asarray(v, dtype=float) for k, v in res.records.items()}
    n = int(np.sum(np.asarray(particles.mobile)))
    t = r["time"]
    gap = ((r["total_energy"] - r["total_energy"][0])
           - ((r["energy_injected"] - r["energy_injected"][0])
              - (r["energy_dissipated"] - r["energy_dissipated"][0]))) / n
    rates = np.diff(gap) / np.diff(t)
    span = t[-1] - t[0]
    return Closure(float(np.mean(rates)), float(np.std(rates, ddof=1) / np.sqrt(len(rates))),
                   float((r["energy_injected"][-1] - r["energy_injected"][0]) / n / span),
                   float((r["energy_dissipated"][-1] - r["energy_dissipated"][0]) / n / span),
                   float((r["bridges_ruptured"][-1] - r["bridges_ruptured"][0]) / n / span),
                   float(r["kinetic_energy"][0] / n), float(r["kinetic_energy"][-1] / n),
                   len(t), wall_s)


class ChannelLoop(NamedTuple):
    """A channel's hysteresis loop (:func:`loop`): per plateau of each leg the control value,
    the phase, and the mean downhill velocity of its last window with its error; the
    fluidization bracket (on the way up) and the solidification bracket (on the way down),
    None where the leg never got there. ``loop`` is the :class:`~wetjax.studies.ramps.Loop`."""

    field: str
    up_values: np.ndarray
    up_fluid: np.ndarray
    up_velocity: np.ndarray
    up_velocity_error: np.ndarray
    down_values: np.ndarray
    down_fluid: np.ndarray
    down_velocity: np.ndarray
    down_velocity_error: np.ndarray
    fluidize: object
    solidify: object
    loop: object

    def plateau_means(self, leg: str) -> tuple[dict, dict]:
        """(means, errors) per plateau of ``leg`` ("up" or "down"): the last window's mean of
        each of :data:`QUANTITIES` and its standard error, channel totals as the average gives
        them (``kinetic_energy`` summed over the mobile disks, ``floor_force`` per unit length,
        (plateaus, 2)). The books behind each V_x, e.g. T_G against g on the way down."""
        if leg not in ("up", "down"):
            raise InvalidInputError(f"leg must be 'up' or 'down', got {leg!r}")
        r = self.loop.first if leg == "up" else self.loop.back
        if r is None or not r.averages:
            return {}, {}
        names = r.averages[0].mean
        return ({q: np.array([np.asarray(a.mean[q])[-1] for a in r.averages]) for q in names},
                {q: np.array([np.asarray(a.error[q])[-1] for a in r.averages])
                 for q in r.averages[0].error})


def loop(scene: Scene, particles: Particles, params: Params, field: str, up_values,
         down_step: float | None, dwell_time: float, *, down_fraction: float | None = None,
         window_time: float | None = None,
         sample_time: float = 5e-3, blocks: int = 5, down_to: float = 0.0,
         progress: bool = False, on_plateau=None,
         checkpoint: str | None = None) -> ChannelLoop:
    """The tilt loop of Fig. 3.14 (``field="tilt_deg"``) or the gravity loop of Figs.
    3.15-3.17 (``field="gravity"``): from the resting pile, ``field`` steps through
    ``up_values``, ``dwell_time`` per plateau, until the channel flows (the ``channel``
    criterion: mean downhill velocity beyond 0.05 and 3 errors, on the plateau's last window
    of ``window_time``, default the whole dwell); then from that state down by ``down_step``
    (> 0; or, with ``down_step=None``, by ``down_fraction`` of the value it flowed at) to
    ``down_to`` until it is solid again. V_x per plateau is the last window's mean
    downhill velocity (Fig. 3.14's V_x against sin(theta) on the way down). ``checkpoint``: a
    file the loop keeps after every plateau and resumes from (:func:`wetjax.studies.ramps.loop`)."""
    from . import ramps

    if (down_step is None) == (down_fraction is None):
        raise InvalidInputError("give exactly one of down_step and down_fraction")
    if down_step is not None and not down_step > 0:
        raise InvalidInputError(f"down_step must be > 0, got {down_step!r}")
    if down_fraction is not None and not 0 < down_fraction < 1:
        raise InvalidInputError(f"down_fraction must lie in (0, 1), got {down_fraction!r}")
    if dwell_time <= 0:
        raise InvalidInputError("dwell_time must be > 0")
    run = _runner()
    dwell = steps_for(dwell_time, params.dt)
    sample = max(1, int(round(sample_time / params.dt)))
    window = steps_for(window_time, params.dt) if window_time else dwell
    window = max(sample * blocks, window - window % (sample * blocks))
    dwell = max(window, dwell - dwell % window)
    average = Average(QUANTITIES, sample_every=sample, window=window, blocks=blocks)
    state = run.initial_state(scene, particles, params)

    def down(last):
        top = float(np.max(last))
        step = down_step if down_step is not None else top * down_fraction
        n = int(math.floor((top - down_to) / step + 1e-9))
        if n < 1:
            raise InvalidInputError(f"the channel flowed at {top:g}: no plateau left above "
                                    f"down_to = {down_to:g}")
        # rounding must not carry the last plateau below down_to (a gravity of -1e-16)
        return np.maximum(top - step * np.arange(1, n + 1), down_to)

    res = ramps.loop(scene, state, params, field, np.asarray(up_values, float), down, dwell,
                     average, "channel", first_to_fluid=True, progress=progress,
                     on_plateau=on_plateau, checkpoint=checkpoint)

    def legs(r):
        if r is None:
            return (np.zeros(0),) * 4
        v = np.array([np.asarray(a.mean["downhill_velocity"])[-1] for a in r.averages])
        e = np.array([np.asarray(a.error["downhill_velocity"])[-1] for a in r.averages])
        return np.asarray(r.values, float), np.asarray(r.fluid), v, e

    up, back = legs(res.first), legs(res.back)
    return ChannelLoop(field, *up, *back, res.first_flip[0],
                       res.back_flip[0] if res.back is not None else None, res)


class BridgeStatistics(NamedTuple):
    """The number of capillary bridges N_LB as a random process (Fig. 3.13), sampled every
    step of a run: its distribution (``counts`` per value ``values``, a fraction of samples),
    mean and variance, the Fano factor variance / mean (1 for Poisson), the largest gap
    between the measured and the Poisson distribution of that mean (``poisson_distance``,
    total variation), the autocorrelation over lags 0..max_lag steps and the correlation
    time: the first lag (in steps of dt) where it falls below 1/e."""

    values: np.ndarray
    counts: np.ndarray
    mean: float
    variance: float
    fano: float
    poisson_distance: float
    autocorrelation: np.ndarray
    correlation_steps: int | None
    samples: int


def bridge_statistics(scene: Scene, state, params: Params, duration: float, *,
                      max_count: int = 200, max_lag: int = 40) -> BridgeStatistics:
    """Sample N_LB every step for ``duration`` from ``state`` (a flow already steady) into a
    histogram of 0..``max_count - 1`` and its autocorrelation up to ``max_lag`` steps."""
    from ..sim.averaging import Autocorrelation, Histogram

    if not scene.wet:
        raise InvalidInputError("bridge statistics need a wet scene")
    run = _runner()
    steps = steps_for(duration, params.dt)
    blocks = 5
    window = max(blocks, steps - steps % blocks)
    average = Average(("bridges",), sample_every=1, window=window, blocks=blocks,
                      histograms=(Histogram("bridges", bins=max_count,
                                            range=(-0.5, max_count - 0.5)),),
                      autocorrelation=Autocorrelation("bridges", max_lag))
    a = run.run(scene, state, params, window, average=average).averages
    counts = np.asarray(a.mean["histogram_bridges"])[-1].astype(float)  # per sample
    if counts.sum() < 1.0 - 1e-9 or counts[-1] > 0:  # samples beyond the histogram's range
        raise InvalidInputError(f"N_LB reached max_count = {max_count}: raise it")
    counts = counts / counts.sum()
    values = np.arange(max_count)
    mean = float(np.sum(values * counts))
    variance = float(np.sum((values - mean) ** 2 * counts))
    log_poisson = values * math.log(max(mean, 1e-300)) - mean - np.array(
        [math.lgamma(k + 1) for k in values])
    distance = 0.5 * float(np.sum(np.abs(counts - np.exp(log_poisson))))
    acf = np.asarray(a.mean["autocorrelation_bridges"])[-1]
    below = np.nonzero(acf < math.exp(-1))[0]
    return BridgeStatistics(values, counts, mean, variance, variance / mean if mean else
                            float("nan"), distance, acf,
                            int(below[0]) if below.size else None, window)
