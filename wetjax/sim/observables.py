"""Observables as pure functions of (scene, state, params) (section 1.2.5).

Each entry of ``OBSERVABLES`` can be named in a :class:`~wetjax.sim.recording.Record`; the
runner evaluates it on the device every ``Record.every`` steps. Observables that need pair
forces (energies, stress) evaluate them here, so a run that records no stress computes none.

Conventions and deviations: the kinetic stress includes the disk masses (eq. 1.2 as printed
omits m_i, which is dimensionally inconsistent unless m = 1); the drift velocity U is the
mass-weighted mean velocity of the mobile disks in the region; the instantaneous granular
temperature is the per-disk mean of ``m |v - U|**2 / 2`` (eq. 1.3 with the time average replaced by
an average over disks). Profiles bin disks by centre into bins of one mean diameter along
``Record.profile_axis`` (default y); profile functions take it as ``axis``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp

from ..errors import InvalidInputError
from ..model import bridges as bridge_ops


def evaluate_state(scene, state, params):
    """The force evaluation at the state (:func:`wetjax.sim.evaluate.evaluate_state`), imported
    on first use: reading a scene file validates observable names without loading the step
    (and jax-md with it), so ``wetjax validate`` and scene-file errors stay fast."""
    from .evaluate import evaluate_state as evaluate

    return evaluate(scene, state, params)


def _mobile(state):
    return state.mobile.astype(state.derivatives.dtype)


def kinetic_energy(scene, state, params):
    """Sum of m v^2 / 2 over mobile disks."""
    v = state.velocity
    return 0.5 * jnp.sum(_mobile(state) * state.mass * jnp.sum(v * v, axis=-1))


def potential_energy(scene, state, params):
    """Pair repulsion + bridge (f_LB min(s, S_c) per bridge) + wall energy."""
    return evaluate_state(scene, state, params).potential_energy


def total_energy(scene, state, params):
    return kinetic_energy(scene, state, params) + potential_energy(scene, state, params)


def energy_injected(scene, state, params):
    """Work done by the body forces since the start."""
    return state.books.injected


def energy_dissipated(scene, state, params):
    """Energy removed by ruptures, drag and damping since the start."""
    return state.books.dissipated


def center_of_mass(scene, state, params):
    """Mass-weighted mean position of the mobile disks (positions are unwrapped)."""
    w = _mobile(state) * state.mass
    return jnp.sum(w[:, None] * state.position, axis=0) / jnp.sum(w)


def center_of_mass_velocity(scene, state, params):
    w = _mobile(state) * state.mass
    return jnp.sum(w[:, None] * state.velocity, axis=0) / jnp.sum(w)


def granular_temperature(scene, state, params):
    """Mean over mobile disks of m |v - U|^2 / 2 (eq. 1.3, instantaneous)."""
    w = _mobile(state)
    dv = state.velocity - center_of_mass_velocity(scene, state, params)
    return 0.5 * jnp.sum(w * state.mass * jnp.sum(dv * dv, -1)) / jnp.sum(w)


def _kinetic_stress_per_disk(scene, state, params, drift):
    dv = state.velocity - drift
    w = (_mobile(state) * state.mass)[:, None, None]
    return w * dv[:, :, None] * dv[:, None, :]


def _static_stress_per_disk(scene, state, params):
    """Half of each pair's r_ij (x) F_ij assigned to each of its two disks (eq. 1.2)."""
    return static_stress_per_disk(evaluate_state(scene, state, params))


def static_stress_per_disk(ev, *, unrolled: bool = False):
    """(N, 2, 2): half of each pair's r_ij (x) F_ij for each of its two disks (eq. 1.2), from a
    force evaluation (:class:`wetjax.sim.evaluate.Evaluation`).

    ``unrolled``: the three distinct components as unrolled slot sums
    (:func:`wetjax.sim.neighbors.slot_sum`) instead of reductions over the slot axis; equal to
    round-off and, on XLA's CPU backend, much cheaper (the averaged stress profile of issue 17
    cost 1.26x the plain run with the reductions, 1.11x with these; docs/performance.md). The
    records keep the reductions, whose round-off the reference trajectories pin bit for bit."""
    g = ev.geometry
    f = jnp.where(g.active, ev.pair_magnitude / g.r, 0.0)  # F_ij = f d, d = r_i - r_j
    if unrolled:
        from .neighbors import slot_sum
        fx, fy = 0.5 * f * g.dx, 0.5 * f * g.dy
        xx, xy, yy = slot_sum(fx * g.dx), slot_sum(fx * g.dy), slot_sum(fy * g.dy)
        return jnp.stack([jnp.stack([xx, xy], -1), jnp.stack([xy, yy], -1)], -2)
    d = (g.dx, g.dy)
    comp = [[0.5 * jnp.sum(f * d[a] * d[b], axis=0) for b in range(2)] for a in range(2)]
    return jnp.stack([jnp.stack(row, -1) for row in comp], -2)


def stress_kinetic(scene, state, params):
    """Kinetic part of eq. 1.2 over the whole box, (2, 2)."""
    drift = center_of_mass_velocity(scene, state, params)
    per = _kinetic_stress_per_disk(scene, state, params, drift)
    return jnp.sum(per, axis=0) / scene.boundary.area


def stress_static(scene, state, params):
    """Static (virial) part of eq. 1.2 over the whole box, (2, 2); positive for compression."""
    return jnp.sum(_static_stress_per_disk(scene, state, params), axis=0) / scene.boundary.area


def stress(scene, state, params):
    return stress_kinetic(scene, state, params) + stress_static(scene, state, params)


def bridge_count(scene, state, params):
    return bridge_ops.count(state.bridges)


def bridges_formed(scene, state, params):
    return state.books.bridges_formed


def bridges_ruptured(scene, state, params):
    return state.books.bridges_ruptured


def rupture_clock(scene, state, params):
    """The rupture-normalised time t' = t f_R / N of eq. 3.1: bridges ruptured since the start
    per mobile disk."""
    return state.books.bridges_ruptured / jnp.sum(_mobile(state))


def position(scene, state, params):
    """The positions (a trajectory when recorded)."""
    return state.position


def velocity(scene, state, params):
    return state.velocity


def bridges_per_disk(scene, state, params):
    return bridge_ops.per_disk(state.bridges)


# --------------------------------------------------------------------------- profiles


def _axis_length(scene, axis):
    return scene.boundary.width if axis == 0 else scene.boundary.height


def profile_bins(scene, axis: int = 1) -> int:
    """Number of bins of one mean diameter along ``axis``."""
    return max(int(_axis_length(scene, axis)), 1)


def _axis_periodic(scene, axis) -> bool:
    return scene.boundary.periodic(axis)


def _bin_index(scene, state, axis):
    """Bin of each disk; immobile disks go to an overflow bin that is dropped."""
    nbins = profile_bins(scene, axis)
    length = _axis_length(scene, axis)
    coord = state.position[:, axis]
    if _axis_periodic(scene, axis):
        coord = jnp.mod(coord, length)
    b = jnp.clip(jnp.floor(coord * nbins / length).astype(jnp.int32), 0, nbins - 1)
    return jnp.where(state.mobile, b, nbins)


def _binned_sum(scene, state, values, axis):
    nbins = profile_bins(scene, axis)
    idx = _bin_index(scene, state, axis)
    out = jnp.zeros((nbins + 1,) + values.shape[1:], values.dtype).at[idx].add(values)
    return out[:nbins]


def _bin_area(scene, axis):
    other = scene.boundary.height if axis == 0 else scene.boundary.width
    return (_axis_length(scene, axis) / profile_bins(scene, axis)) * other


def profile_velocity(scene, state, params, axis: int = 1):
    """Mass-weighted drift velocity per bin, (bins, 2)."""
    m = state.mass
    mom = _binned_sum(scene, state, m[:, None] * state.velocity, axis)
    mass = _binned_sum(scene, state, m, axis)
    return mom / jnp.maximum(mass, 1e-300)[:, None]


def profile_area_fraction(scene, state, params, axis: int = 1):
    """Area fraction per bin: total and per species (species 0, 1), (bins, 3)."""
    area = jnp.pi * state.radius**2
    per_species = jnp.stack([area * (state.species == s) for s in (0, 1)], -1)
    values = jnp.concatenate([area[:, None], per_species], -1)
    return _binned_sum(scene, state, values, axis) / _bin_area(scene, axis)


def profile_temperature(scene, state, params, axis: int = 1):
    """Granular temperature per bin relative to the bin's drift velocity, (bins,)."""
    u = profile_velocity(scene, state, params, axis)
    idx = jnp.minimum(_bin_index(scene, state, axis), profile_bins(scene, axis) - 1)
    dv = state.velocity - u[idx]
    e = 0.5 * state.mass * jnp.sum(dv * dv, -1)
    n = _binned_sum(scene, state, jnp.ones_like(e), axis)
    return _binned_sum(scene, state, e, axis) / jnp.maximum(n, 1.0)


def profile_bridges(scene, state, params, axis: int = 1):
    """Bridges per disk, averaged per bin, (bins,)."""
    per = bridge_ops.per_disk(state.bridges).astype(state.derivatives.dtype)
    n = _binned_sum(scene, state, jnp.ones_like(per), axis)
    return _binned_sum(scene, state, per, axis) / jnp.maximum(n, 1.0)


def profile_ruptures(scene, state, params, axis: int = 1):
    """Cumulative ruptures of the disks now in each bin (difference records for a rate), (bins,)."""
    per = state.ruptures_per_disk.astype(state.derivatives.dtype)
    return _binned_sum(scene, state, per, axis)


def profile_stress(scene, state, params, axis: int = 1):
    """Stress per bin: kinetic and static parts, (bins, 2, 2, 2) = (bin, part, a, b)."""
    u = profile_velocity(scene, state, params, axis)
    idx = jnp.minimum(_bin_index(scene, state, axis), profile_bins(scene, axis) - 1)
    dv = state.velocity - u[idx]
    w = (_mobile(state) * state.mass)[:, None, None]
    kin = _binned_sum(scene, state, w * dv[:, :, None] * dv[:, None, :], axis)
    sta = _binned_sum(scene, state, _static_stress_per_disk(scene, state, params), axis)
    return jnp.stack([kin, sta], axis=1) / _bin_area(scene, axis)


OBSERVABLES = {
    "kinetic_energy": kinetic_energy,
    "potential_energy": potential_energy,
    "total_energy": total_energy,
    "energy_injected": energy_injected,
    "energy_dissipated": energy_dissipated,
    "center_of_mass": center_of_mass,
    "center_of_mass_velocity": center_of_mass_velocity,
    "granular_temperature": granular_temperature,
    "stress": stress,
    "stress_kinetic": stress_kinetic,
    "stress_static": stress_static,
    "bridges": bridge_count,
    "bridges_formed": bridges_formed,
    "bridges_ruptured": bridges_ruptured,
    "rupture_clock": rupture_clock,
    "bridges_per_disk": bridges_per_disk,
    "position": position,
    "velocity": velocity,
    "profile_velocity": profile_velocity,
    "profile_area_fraction": profile_area_fraction,
    "profile_temperature": profile_temperature,
    "profile_bridges": profile_bridges,
    "profile_ruptures": profile_ruptures,
    "profile_stress": profile_stress,
}

WET_ONLY = {"bridges", "bridges_per_disk", "profile_bridges", "profile_ruptures",
            "rupture_clock"}
PROFILES = {name for name in OBSERVABLES if name.startswith("profile_")}


@dataclass(frozen=True)
class Observable:
    """A quantity of the user's own, recorded or averaged beside the built-in ones (like
    diffrax's ``SaveAt(fn=...)``): ``fn(scene, state, params) -> array`` of a fixed shape,
    traced on the device (pure jax.numpy), reported under ``name``. ``wet_only``: it reads the
    bridges (a dry scene is refused). In a :class:`~wetjax.sim.averaging.Average` its window
    mean, block standard error and sample standard deviation are reported like a built-in
    scalar's."""

    name: str
    fn: Callable
    wet_only: bool = False

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise InvalidInputError(f"Observable name must be an identifier, got {self.name!r}")
        if not callable(self.fn):
            raise InvalidInputError(f"Observable {self.name!r}: fn must be callable "
                                    "fn(scene, state, params) -> array")


def user_observables(functions, taken, owner: str) -> tuple[Observable, ...]:
    """``functions`` (Observables, bare callables named by ``__name__``, or a mapping name ->
    callable) as a tuple of :class:`Observable`; a name in ``taken`` (a built-in) or given
    twice is refused."""
    if isinstance(functions, dict):
        items = [Observable(k, v) for k, v in sorted(functions.items())]
    else:
        items = [f if isinstance(f, Observable) else Observable(getattr(f, "__name__", ""), f)
                 for f in ((functions,) if callable(functions) else tuple(functions))]
    names = [o.name for o in items]
    clash = sorted(set(names) & set(taken))
    if clash:
        raise InvalidInputError(f"{owner}: function name(s) {clash} are built-in names; rename "
                                "them")
    if len(set(names)) != len(names):
        raise InvalidInputError(f"{owner}: a function name is given twice in {names}")
    return tuple(items)


def energy_balance(scene, state, params, initial_energy):
    """(stored change, injected, dissipated, residual) with
    residual = (E_kin + U - E_0) - (injected - dissipated); 0 for exact books."""
    stored = total_energy(scene, state, params) - initial_energy
    injected = state.books.injected
    dissipated = state.books.dissipated
    return stored, injected, dissipated, stored - (injected - dissipated)
