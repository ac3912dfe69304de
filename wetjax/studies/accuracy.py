"""Measurements behind the accuracy study (thesis section 1.3.2, Fig. 1.7, and beyond): energy
fluctuation against dt, error against wall time, and the largest stable time step.

Each function compiles its scene once: dt is a dynamic parameter and the chunk length is fixed,
so sweeping dt re-uses one program. Wall times are measured on compiled, warmed-up code.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import jax
import numpy as np

from ..errors import UnstableRunError
from ..model.parameters import Params
from ..model.particles import Particles
from ..model.scene import Scene
from ..sim import observables
from ..sim.recording import Record
from ..sim.runner import initial_state, run

CHUNK = 500  # steps per compiled chunk (and the record interval)


class ChunkClock:
    """``on_chunk`` hook timing each chunk. A neighbour-overflow repair inside a timed run
    re-compiles once; the median chunk time excludes such spikes, so wall times are steady-state
    costs (median chunk time x number of chunks)."""

    def __init__(self):
        self.stamps: list[float] = []

    def start(self):
        self.stamps = [time.perf_counter()]

    def __call__(self, state, records):
        jax.block_until_ready(state.derivatives)
        self.stamps.append(time.perf_counter())

    def steady_seconds(self, steps: int, chunk: int) -> float:
        durations = np.diff(self.stamps)
        return float(np.median(durations)) * steps / chunk


def steps_for(t_end: float, dt: float, unit: int = CHUNK) -> int:
    """Number of steps, a multiple of ``unit``, closest to t_end / dt (at least one unit)."""
    return max(unit, int(round(t_end / dt / unit)) * unit)


class EnergyTrace(NamedTuple):
    """Energy record of one run. ``balance`` is the energy-book residual
    ``E_kin + U - E_0 - (injected - dissipated)``: the integration error, also with bridges
    (ruptures remove f_LB S_c each) and drag."""

    dt: float
    steps: int
    time: np.ndarray
    total_energy: np.ndarray
    balance: np.ndarray
    wall_seconds: float
    stable: bool
    failed_step: int | None

    def relative_error(self) -> float:
        """max |balance| / |E_0| (inf for a failed run)."""
        if not self.stable:
            return math.inf
        return float(np.max(np.abs(self.balance)) / max(abs(self.total_energy[0]), 1e-300))


def energy_trace(scene: Scene, particles: Particles, params: Params, t_end: float,
                 record_every: int = 100) -> EnergyTrace:
    """Total energy and energy-book residual every ``record_every`` steps up to ~t_end, and the
    wall time of the run (compiled beforehand on a short run of the same chunk)."""
    record = Record(("total_energy", "energy_injected", "energy_dissipated"), every=record_every)
    state = initial_state(scene, particles, params, check_dt=False)
    steps = steps_for(t_end, float(params.dt))
    t0 = time.perf_counter()
    clock = ChunkClock()
    try:
        # the study measures the energy error itself, at time steps beyond the guard too
        warm = run(scene, state, params, CHUNK, record, chunk_steps=CHUNK, check_energy=False)
        jax.block_until_ready(warm.state.derivatives)
        clock.start()
        res = run(scene, state, params, steps, record, chunk_steps=CHUNK, on_chunk=clock,
                  check_energy=False)
    except UnstableRunError as err:
        return EnergyTrace(float(params.dt), steps, np.array([]), np.array([]), np.array([]),
                           time.perf_counter() - t0, False, err.step)
    wall = clock.steady_seconds(steps, CHUNK)
    e0 = float(observables.total_energy(scene, state, params))
    total = np.concatenate([[e0], res["total_energy"]])
    books = np.concatenate([[0.0], res["energy_injected"] - res["energy_dissipated"]])
    return EnergyTrace(float(params.dt), steps, np.concatenate([[0.0], res["time"]]), total,
                       total - e0 - books, wall, True, None)


def power_law_fit(x, y) -> tuple[float, float]:
    """(exponent, prefactor) of a least-squares fit y = prefactor x**exponent in log-log."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = (x > 0) & (y > 0) & np.isfinite(y)
    if keep.sum() < 2:
        return math.nan, math.nan
    slope, intercept = np.polyfit(np.log(x[keep]), np.log(y[keep]), 1)
    return float(slope), float(math.exp(intercept))


TRAJECTORY_UNIT = 250  # step granularity of trajectory runs (dt is adjusted to hit t exactly)


def final_positions(scene: Scene, particles: Particles, params: Params, t_end: float):
    """Positions after exactly ``t_end / dt`` steps (dt must divide t_end into a multiple of
    TRAJECTORY_UNIT steps), the end time and the wall time of the warmed-up run."""
    state = initial_state(scene, particles, params, check_dt=False)
    steps = int(round(t_end / float(params.dt)))
    unit = TRAJECTORY_UNIT
    jax.block_until_ready(run(scene, state, params, unit, chunk_steps=unit,
                              check_energy=False).state.derivatives)
    clock = ChunkClock()
    clock.start()
    res = run(scene, state, params, steps, chunk_steps=unit, on_chunk=clock, check_energy=False)
    return np.asarray(res.state.position), steps * float(params.dt), clock.steady_seconds(
        steps, unit)


def dt_hitting(t_end: float, dt: float, unit: int = TRAJECTORY_UNIT) -> float:
    """The dt closest to ``dt`` that reaches t_end in a whole multiple of ``unit`` steps."""
    steps = max(unit, int(round(t_end / dt / unit)) * unit)
    return t_end / steps


def largest_stable_dt(scene: Scene, particles: Particles, params: Params, t_end: float,
                      candidates, tolerance: float = 0.05) -> tuple[float | None, list[dict]]:
    """Largest dt among ``candidates`` whose run to t_end neither fails (UnstableRunError) nor
    drifts in total energy by more than ``tolerance`` relative to the initial kinetic+potential
    energy scale. Returns (dt or None, per-candidate rows)."""
    rows = []
    best = None
    for dt in sorted(candidates):
        tr = energy_trace(scene, particles, params.replace(dt=dt), t_end)
        drift = tr.relative_error()
        ok = drift < tolerance
        rows.append({"dt": dt, "stable": tr.stable, "failed_step": tr.failed_step,
                     "relative_energy_drift": drift, "accepted": ok})
        if ok:
            best = dt
    return best, rows
