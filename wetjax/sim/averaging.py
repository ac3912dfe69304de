"""Time averages accumulated inside the compiled loop: the measurement layer of the driven steady
states of chapters 3 and 4.

An :class:`Average` is passed to a run beside the scene, like a
:class:`~wetjax.sim.recording.Record` (diffrax's ``SaveAt`` beside the problem). Every
``sample_every`` steps the run samples its quantities on the device and adds them to per-block
sums; a window of ``window`` steps is ``blocks`` blocks, and each finished window gives one
average with the standard error of the mean from its block averages (and, for directly averaged
quantities, the standard deviation of the samples). Sums live on the device for one chunk and on
the host for the open blocks only, so memory does not grow with the run length.

Conventions (thesis section 1.2.5, chapter 4):

* Profiles bin disk centres in bins of ``Bins.width`` (one mean diameter by default) along
  ``Bins.axis`` starting at ``Bins.origin`` (``centered=True`` centres bin 0 on the origin, as
  eq. 4.2 needs at x = 0). Only mobile disks are binned.
* Ratios are ratios of time averages: the velocity profile of a window is
  ``<sum m v> / <sum m>`` per bin, not the time average of instantaneous bin means (those are
  biased in sparse bins). The granular temperature and the kinetic stress are taken relative to
  the window's local mean flow (eq. 1.3): ``T = [<sum m v^2/2> - |<sum m v>|^2 / (2 <sum m>)] /
  <n>`` per disk, ``sigma^k_ab = [<sum m v_a v_b> - <sum m v_a><sum m v_b>/<sum m>] / A_bin``.
* ``subtract_drift``: velocities are taken relative to the instantaneous centre-of-mass velocity
  of the mobile disks (a disordered solid drifts as a whole under b = 0).
* Rates (ruptures, dissipated power) are differences since the previous sample divided by the
  sample interval; the first sample of a run counts from the run's start.
* Pair histograms count each pair once; disk histograms each mobile disk once; values outside
  the range are counted in ``outside`` so that every pair or disk is counted.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InvalidInputError
from ..model import bridges as bridge_ops
from ..model.scene import Scene
from . import observables


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
        raise InvalidInputError(f"{name} must be a whole number of steps > 0, got {value!r}")
    return int(value)


def _finite(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer) \
            or not math.isfinite(value):
        raise InvalidInputError(f"{name} must be a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Bins:
    """Profile bins: along ``axis`` (0: x, 1: y) of width ``width`` (mean diameters), edges at
    ``origin + k width`` (``centered``: bin 0 centred on ``origin``, as eq. 4.2's bins at x = 0
    and x = L/2 with an even number of bins). A periodic axis is tiled exactly (the width is
    adjusted to a whole number of bins over the box); a walled axis is binned from ``origin``
    over ``extent`` (default: the channel's height up to its top wall). ``subtract_drift``:
    velocity profiles relative to the centre-of-mass velocity of the mobile disks."""

    axis: int = 1
    width: float = 1.0
    origin: float = 0.0
    extent: float | None = None
    subtract_drift: bool = False
    centered: bool = False

    def __post_init__(self):
        if self.axis not in (0, 1) or isinstance(self.axis, bool):
            raise InvalidInputError(f"Bins.axis must be 0 (x) or 1 (y), got {self.axis!r}")
        if _finite(self.width, "Bins.width") <= 0:
            raise InvalidInputError(f"Bins.width must be > 0, got {self.width!r}")
        _finite(self.origin, "Bins.origin")
        if self.extent is not None and _finite(self.extent, "Bins.extent") <= 0:
            raise InvalidInputError(f"Bins.extent must be > 0, got {self.extent!r}")
        for flag in ("subtract_drift", "centered"):
            if not isinstance(getattr(self, flag), bool):
                raise InvalidInputError(f"Bins.{flag} must be True or False")

    def periodic(self, boundary) -> bool:
        return boundary.periodic(self.axis)

    def length(self, boundary) -> float:
        """The binned length along the axis; raises where the boundary has none."""
        if self.periodic(boundary):
            return float(boundary.width if self.axis == 0 else boundary.height)
        if self.extent is not None:
            return float(self.extent)
        if boundary.top_wall:
            return float(boundary.top_wall) - self.origin
        raise InvalidInputError(
            "profiles along y of a channel with a free top need Bins(axis=1, extent=...): the "
            "height to bin over is not set by the boundary")

    def count(self, boundary) -> int:
        n = self.length(boundary) / self.width
        return max(int(round(n)) if self.periodic(boundary) else int(math.ceil(n - 1e-9)), 1)

    def bin_width(self, boundary) -> float:
        if self.periodic(boundary):
            return self.length(boundary) / self.count(boundary)
        return self.width

    def start(self, boundary) -> float:
        """The lower edge of bin 0."""
        return self.origin - (0.5 * self.bin_width(boundary) if self.centered else 0.0)

    def centers(self, boundary) -> np.ndarray:
        """Bin centres along the axis (host array)."""
        w = self.bin_width(boundary)
        return self.start(boundary) + w * (np.arange(self.count(boundary)) + 0.5)

    def bin_area(self, boundary) -> float:
        other = boundary.height if self.axis == 0 else boundary.width
        return self.bin_width(boundary) * float(other)

    def index(self, boundary, coordinate) -> jax.Array:
        """Bin of each coordinate; outside a walled axis's range: clipped to the end bins."""
        n = self.count(boundary)
        w = self.bin_width(boundary)
        u = coordinate - self.start(boundary)
        if self.periodic(boundary):
            u = jnp.mod(u, self.length(boundary))
        return jnp.clip(jnp.floor(u / w).astype(jnp.int32), 0, n - 1)


# --------------------------------------------------------------------------- samples


class Clock(NamedTuple):
    """What rates are measured against: the counters at the previous sample."""

    time: jax.Array
    ruptures_per_disk: jax.Array | None
    bridges_ruptured: jax.Array
    rupture_energy: jax.Array
    drag: jax.Array
    damping: jax.Array


def clock_of(state) -> Clock:
    b = state.books
    return Clock(state.time, state.ruptures_per_disk, b.bridges_ruptured, b.rupture, b.drag,
                 b.damping)


class Sample:
    """One sample of a state: the pieces quantities share, each computed once per sample when
    first asked for (trace time: a quantity nobody asks for compiles nothing)."""

    def __init__(self, scene: Scene, state, params, bins: Bins, previous: Clock,
                 binned_stress: bool = False):
        self.scene, self.state, self.params, self.bins = scene, state, params, bins
        self.previous = previous
        # the static stress rides in the moments' one scatter when a profile needs it
        self.binned_stress = binned_stress
        self._cache: dict[str, Any] = {}
        self.dtype = state.derivatives.dtype

    def _cached(self, key, make):
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    @property
    def mobile(self):
        return self._cached("mobile", lambda: self.state.mobile.astype(self.dtype))

    @property
    def n_mobile(self):
        return self._cached("n_mobile", lambda: jnp.sum(self.mobile))

    @property
    def mass(self):
        return self._cached("mass", lambda: self.mobile * self.state.mass)

    @property
    def drift(self):
        """Centre-of-mass velocity of the mobile disks."""
        return self._cached("drift", lambda: observables.center_of_mass_velocity(
            self.scene, self.state, self.params))

    @property
    def velocity(self):
        """Velocities, relative to the drift when the bins say so."""
        def make():
            v = self.state.velocity
            return v - self.drift if self.bins.subtract_drift else v
        return self._cached("velocity", make)

    @property
    def bin(self):
        """Bin of each disk; immobile disks in an overflow bin that is dropped."""
        def make():
            b = self.bins.index(self.scene.boundary, self.state.position[:, self.bins.axis])
            return jnp.where(self.state.mobile, b, self.nbins)
        return self._cached("bin", make)

    @property
    def nbins(self) -> int:
        return self.bins.count(self.scene.boundary)

    def binned(self, values):
        out = jnp.zeros((self.nbins + 1,) + values.shape[1:], values.dtype)
        return out.at[self.bin].add(values)[: self.nbins]

    @property
    def evaluation(self):
        def make():
            from .evaluate import evaluate_state  # the step's modules, loaded on first use
            return evaluate_state(self.scene, self.state, self.params)
        return self._cached("evaluation", make)

    @property
    def pairs(self):
        """Per-slot pair data, each pair once (slot of disk i with partner j > i): a dict of
        (K, N) arrays: ``once``, ``overlap`` (contact - r), ``repulsion`` (the repulsive force
        magnitude on overlapping pairs), ``bridged``, ``bridge_force``, ``separation``."""
        def make():
            ev = self.evaluation
            g = ev.geometry
            n = self.state.n
            i = jnp.arange(n)[None, :]
            once = g.active & (g.partner > i) & (g.partner < n)
            f_rep, _ = self.scene.repulsion.pair(g.r, g.contact, g.reduced_radius, self.params)
            touching = once & (g.r < g.contact)
            out = {"once": once, "touching": touching, "r": g.r, "geometry": g,
                   "repulsion": jnp.where(touching, f_rep, 0.0)}
            if self.state.bridges is not None:
                from .layouts import slot_major
                bridged = slot_major(self.state.bridges) & once
                s = g.r - g.contact
                radius_i = self.state.radius[None, :]
                from .neighbors import gather
                radius_j = gather(self.state.radius, g.partner)
                f_cap, _ = self.scene.bridges.pair(s, radius_i, radius_j, self.params)
                out.update(bridged=bridged, separation=s,
                           bridge_force=jnp.where(bridged, f_cap, 0.0))
            return out
        return self._cached("pairs", make)

    @property
    def contacts_per_disk(self):
        def make():
            g = self.evaluation.geometry
            from .neighbors import slot_sum
            touching = g.active & (g.r < g.contact)
            return slot_sum(touching.astype(self.dtype))
        return self._cached("contacts", make)

    @property
    def bridges_per_disk(self):
        return self._cached("bridges_per_disk", lambda: bridge_ops.per_disk(
            self.state.bridges).astype(self.dtype))

    @property
    def interval(self):
        return self.state.time - self.previous.time

    @property
    def static_stress_per_disk(self):
        """(N, 2, 2), eq. 1.2, as unrolled slot sums (see
        :func:`wetjax.sim.observables.static_stress_per_disk`)."""
        def make():
            return observables.static_stress_per_disk(self.evaluation, unrolled=True)
        return self._cached("static_stress", make)


class Quantity(NamedTuple):
    """A sampled quantity: ``raw(sample) -> dict of arrays`` summed over samples, and
    ``finish(means, context) -> value`` turning the mean raw arrays of a window (or a block) into
    the reported value. ``direct``: the value is the mean of one raw array (its sample standard
    deviation is reported too)."""

    kind: str  # "scalar", "profile" or "histogram"
    raw: Callable
    finish: Callable
    wet_only: bool = False
    direct: bool = False


def _direct(kind: str, fn, wet_only: bool = False) -> Quantity:
    return Quantity(kind, lambda s: {"value": fn(s)}, lambda m, c: m["value"], wet_only, True)


def _ratio(kind, numerator, denominator, wet_only=False) -> Quantity:
    def finish(m, c):
        den = m["den"]
        den = den[..., None] if np.ndim(m["num"]) > np.ndim(den) else den
        return np.where(den > 0, m["num"] / np.where(den > 0, den, 1.0), np.nan)
    return Quantity(kind, lambda s: {"num": numerator(s), "den": denominator(s)}, finish, wet_only)


def _kinetic_energy(s):
    return observables.kinetic_energy(s.scene, s.state, s.params)


def _per_disk_moments(s):
    """Per-disk columns of every moment a profile or a global average needs: m, n, m v (2),
    m v v^T (4) and the disk area by species (3)."""
    v = s.velocity
    m = s.mass
    area = jnp.pi * s.state.radius**2 * s.mobile
    return jnp.concatenate([
        m[:, None], s.mobile[:, None], m[:, None] * v,
        (m[:, None, None] * v[:, :, None] * v[:, None, :]).reshape(-1, 4),
        jnp.stack([area, area * (s.state.species == 0), area * (s.state.species == 1)], -1)],
        axis=-1)


def _split_moments(columns):
    lead = columns.shape[:-1]
    out = {"m": columns[..., 0], "n": columns[..., 1], "mv": columns[..., 2:4],
           "mvv": columns[..., 4:8].reshape(lead + (2, 2)), "area": columns[..., 8:11]}
    if columns.shape[-1] > 11:
        out["static"] = columns[..., 11:15].reshape(lead + (2, 2))
    return out


def _moments(s, binned: bool):
    """Sums of m, n, m v, m v v^T and the area by species, per bin (one scatter for all
    profiles of a sample, the static stress included when a profile needs it) or over the
    box."""
    key = "binned_moments" if binned else "moments"
    def make():
        columns = _per_disk_moments(s)
        if binned and s.binned_stress:
            columns = jnp.concatenate(
                [columns, s.static_stress_per_disk.reshape(-1, 4).astype(columns.dtype)], -1)
        return _split_moments(s.binned(columns) if binned else jnp.sum(columns, axis=0))
    return s._cached(key, make)


def _flow_moments(s, binned: bool):
    """The moments the mean-flow-relative quantities need (m, n, m v, m v v^T)."""
    return {k: v for k, v in _moments(s, binned).items() if k not in ("area", "static")}


def _temperature(m, c):
    """Granular temperature per disk relative to the mean flow of the window (eq. 1.3)."""
    mass = np.where(m["m"] > 0, m["m"], 1.0)
    flux = np.trace(m["mvv"], axis1=-2, axis2=-1)
    mean_flow = np.sum(m["mv"] ** 2, -1) / mass
    n = np.where(m["n"] > 0, m["n"], np.nan)
    return 0.5 * (flux - mean_flow) / n


def _kinetic_stress(m, c):
    """Kinetic stress relative to the window's mean flow, per unit area (eq. 1.2)."""
    mass = np.where(m["m"] > 0, m["m"], 1.0)[..., None, None]
    mv = m["mv"]
    return (m["mvv"] - mv[..., :, None] * mv[..., None, :] / mass) / c["area"]


def _stress_total(m, c):
    return _kinetic_stress(m, c) + m["static"] / c["area"]


def _stress_profile(m, c):
    """(bins, 2, 2, 2): (bin, part (kinetic, static), a, b), per unit area of the bin."""
    return np.stack([_kinetic_stress(m, c), m["static"] / c["area"]], axis=-3)


def _shear_rate(m, c):
    """d<v_par>/d(axis) of the window's velocity profile (central differences, periodic on a
    periodic axis); v_par is the component perpendicular to the binning axis."""
    axis = c["bins"].axis
    mass = np.where(m["m"] > 0, m["m"], np.nan)
    v = m["mv"][..., 1 - axis] / mass
    w = c["bin_width"]
    if c["periodic"]:
        return (np.roll(v, -1, axis=-1) - np.roll(v, 1, axis=-1)) / (2 * w)
    return np.gradient(v, w, axis=-1)


def _body_acceleration(s):
    """Net body force on the mobile disks over their mass, (2,): the acceleration of a rigid
    body (section 4.2.1: a finite solid sample is pushed by the imbalance of the drive)."""
    st = s.state
    force = sum(b.force(st.position, st.mass, s.params, s.scene.boundary)
                for b in s.scene.body_forces) if s.scene.body_forces else jnp.zeros_like(
        st.position)
    return jnp.sum(s.mobile[:, None] * force, 0) / jnp.sum(s.mass)


def _wall_pressure(s):
    """Force per unit length that the mobile disks exert on the top wall (2-D pressure, the
    wall's share of the momentum balance: in a steady channel it equals S_yy at the top)."""
    st = s.state
    box = s.scene.boundary
    magnitude, _ = s.scene.repulsion.pair(box.top_wall - st.position[:, 1], st.radius,
                                          st.radius, s.params)
    return jnp.sum(s.mobile * magnitude) / box.width


def _floor_force(s):
    """Net force of the immobile disks (the floor) on the mobile ones, (2,), per unit length
    of floor: what is left of the total force on the mobile disks after the body forces, the
    drag and the walls (pairs of mobile disks cancel by Newton's third law). Its x part is
    minus the shear stress the flow puts on the floor; a steady flow down the channel needs it
    to balance the downhill weight, N m g sin(theta) / L."""
    st = s.state
    ev = s.evaluation
    total = jnp.sum(s.mobile[:, None] * ev.force, 0)
    if ev.body_force is not None:
        total = total - jnp.sum(ev.body_force, 0)
    if s.scene.drag:
        total = total + s.params.drag * jnp.sum(s.mobile[:, None] * st.velocity, 0)
    box = s.scene.boundary
    if box.has_walls:
        wall, _ = box.wall_force(st.position, st.radius, s.scene.repulsion, s.params)
        total = total - jnp.sum(s.mobile[:, None] * wall, 0)
    return total / box.width


def _delta_vy(s):
    """<m v_y> and <m> in the x-bins centred on x = 0 (= L) and x = L/2 (eq. 4.2)."""
    box = s.scene.boundary
    width = s.bins.bin_width(box) if s.bins.axis == 0 else 1.0
    length = float(box.width)
    x = jnp.mod(s.state.position[:, 0], length)
    near_edge = (jnp.minimum(x, length - x) < 0.5 * width)
    near_center = jnp.abs(x - 0.5 * length) < 0.5 * width
    vy = s.velocity[:, 1]
    m = s.mass
    return {"mv_edge": jnp.sum(jnp.where(near_edge, m * vy, 0.0)),
            "m_edge": jnp.sum(jnp.where(near_edge, m, 0.0)),
            "mv_center": jnp.sum(jnp.where(near_center, m * vy, 0.0)),
            "m_center": jnp.sum(jnp.where(near_center, m, 0.0))}


def _delta_vy_finish(m, c):
    edge = m["mv_edge"] / np.where(m["m_edge"] > 0, m["m_edge"], np.nan)
    center = m["mv_center"] / np.where(m["m_center"] > 0, m["m_center"], np.nan)
    return edge - center


def _rupture_increments(s):
    """Ruptures since the previous sample per disk, each rupture counted half for each of its
    two disks, so that the profile sums to the global rupture rate f_R."""
    return 0.5 * (s.state.ruptures_per_disk - s.previous.ruptures_per_disk).astype(s.dtype)


def _dissipated_power(s):
    b, p = s.state.books, s.previous
    lost = (b.rupture - p.rupture_energy) + (b.drag - p.drag) + (b.damping - p.damping)
    return lost / s.interval


def _deep_contacts(s):
    """Touching pairs whose centres are closer than half their contact distance (overlap >
    (R_i + R_j) / 2): a soft law's finite barrier is being crossed (a head-on collision that
    reaches r = 0 has passed through). Reported as a fraction of the touching pairs."""
    pairs = s.pairs
    deep = pairs["touching"] & (pairs["r"] < 0.5 * pairs["geometry"].contact)
    return {"num": jnp.sum(deep.astype(s.dtype)),
            "den": jnp.sum(pairs["touching"].astype(s.dtype))}


def _disks_outside(s):
    """Mobile disks whose centre lies below y = 0 (through the floor) or above the top wall:
    escapes a channel must not have."""
    y = s.state.position[:, 1]
    box = s.scene.boundary
    out = y < 0.0
    top = box.top_wall
    if top is not None:
        out = out | (y > top)
    return jnp.sum(s.mobile * out.astype(s.dtype))


def _stretched_fraction(s):
    pairs = s.pairs
    stretched = pairs["bridged"] & (pairs["separation"] > 0)
    return {"num": jnp.sum(stretched.astype(s.dtype)),
            "den": jnp.sum(pairs["bridged"].astype(s.dtype))}


QUANTITIES: dict[str, Quantity] = {
    # global, averaged directly
    "kinetic_energy": _direct("scalar", _kinetic_energy),
    "potential_energy": _direct("scalar", lambda s: s.evaluation.potential_energy),
    "total_energy": _direct("scalar",
                            lambda s: _kinetic_energy(s) + s.evaluation.potential_energy),
    "bridges": _direct("scalar", lambda s: jnp.sum(s.bridges_per_disk) / 2, wet_only=True),
    "center_of_mass_velocity": _direct("scalar", lambda s: s.drift),
    "body_acceleration": _direct("scalar", lambda s: _body_acceleration(s)),
    "downhill_velocity": _direct("scalar", lambda s: s.drift[0]),
    "flow_rate": _direct("scalar", lambda s: jnp.sum(s.mobile * s.state.velocity[:, 0])
                         / s.scene.boundary.width),
    "wall_pressure": _direct("scalar", _wall_pressure),
    "floor_force": _direct("scalar", _floor_force),
    "power_injected": _direct("scalar", lambda s: s.state.books.power_injected),
    "power_dissipated": _direct("scalar", _dissipated_power),
    "rupture_rate": _direct("scalar", lambda s: (s.state.books.bridges_ruptured
                                                 - s.previous.bridges_ruptured).astype(s.dtype)
                            / (s.interval * s.n_mobile), wet_only=True),
    "stress_static": Quantity("scalar", lambda s: {"static": jnp.sum(s.static_stress_per_disk,
                                                                      0)},
                              lambda m, c: m["static"] / c["area"]),
    # global, from moments of the window
    "granular_temperature": Quantity("scalar", lambda s: _flow_moments(s, False), _temperature),
    "stress_kinetic": Quantity("scalar", lambda s: _flow_moments(s, False), _kinetic_stress),
    "stress": Quantity("scalar", lambda s: {**_flow_moments(s, False),
                                            "static": jnp.sum(s.static_stress_per_disk, 0)},
                       _stress_total),
    "bridges_per_disk": _ratio("scalar", lambda s: jnp.sum(s.mobile * s.bridges_per_disk),
                               lambda s: s.n_mobile, wet_only=True),
    "contacts_per_disk": _ratio("scalar", lambda s: jnp.sum(s.mobile * s.contacts_per_disk),
                                lambda s: s.n_mobile),
    "stretched_bridge_fraction": Quantity("scalar", _stretched_fraction,
                                          _ratio("scalar", None, None).finish, wet_only=True),
    "delta_vy": Quantity("scalar", _delta_vy, _delta_vy_finish),
    "deep_contact_fraction": Quantity("scalar", _deep_contacts,
                                      _ratio("scalar", None, None).finish),
    "disks_outside": _direct("scalar", _disks_outside),
    # profiles
    "profile_count": _direct("profile", lambda s: _moments(s, True)["n"]),
    "profile_area_fraction": Quantity(
        "profile", lambda s: {"area": _moments(s, True)["area"]},
        lambda m, c: m["area"] / c["bin_area"]),
    "profile_velocity": _ratio("profile", lambda s: _moments(s, True)["mv"],
                               lambda s: _moments(s, True)["m"]),
    "profile_temperature": Quantity("profile", lambda s: _flow_moments(s, True), _temperature),
    "profile_bridges": _ratio("profile", lambda s: s.binned(s.mobile * s.bridges_per_disk),
                              lambda s: s.binned(s.mobile), wet_only=True),
    "profile_contacts": _ratio("profile", lambda s: s.binned(s.mobile * s.contacts_per_disk),
                               lambda s: s.binned(s.mobile)),
    "profile_rupture_rate": _ratio(
        "profile", lambda s: s.binned(s.mobile * _rupture_increments(s)) / s.interval,
        lambda s: s.binned(s.mobile), wet_only=True),
    "profile_stress": Quantity("profile", lambda s: {**_flow_moments(s, True),
                                                     "static": _moments(s, True)["static"]},
                               lambda m, c: _stress_profile(m, {**c, "area": c["bin_area"]})),
    "profile_shear_rate": Quantity("profile", lambda s: {"mv": _moments(s, True)["mv"],
                                                         "m": _moments(s, True)["m"]},
                                   _shear_rate),
}

PROFILES = {k for k, q in QUANTITIES.items() if q.kind == "profile"}
NEEDS_X_BINS = {"delta_vy"}


# --------------------------------------------------------------------------- histograms


HISTOGRAM_QUANTITIES = {
    # name: (what is counted, needs bridges)
    "bridges_per_disk": ("mobile disks by their number of bridges", True),
    "contacts_per_disk": ("mobile disks by their number of contacts", False),
    "bridges": ("samples by the total number of bridges", True),
    "repulsive_force": ("overlapping pairs by their repulsive force magnitude", False),
    "bridge_force": ("bridged pairs by their bridge force magnitude", True),
    "bridge_separation": ("bridged pairs by their surface separation", True),
    "bridges_vs_area_fraction": ("mobile disks by (local area fraction of their bin, number "
                                 "of bridges)", True),
    "strongest_force_position": ("samples by the profile bin of the pair with the largest "
                                 "repulsive force", False),
}
_COUNTS = ("bridges_per_disk", "contacts_per_disk")


@dataclass(frozen=True)
class Histogram:
    """A distribution accumulated in the loop: ``quantity`` (a key of
    ``HISTOGRAM_QUANTITIES``) counted into ``bins`` equal bins over ``range`` = (lo, hi).
    Integer counts (bridges or contacts per disk) default to one bin per integer 0..``bins-1``.
    ``bridges_vs_area_fraction`` bins the area fraction over ``range`` and the bridges 0..
    ``max_count``; ``strongest_force_position`` uses the profile bins of the average."""

    quantity: str
    bins: int | None = None
    range: tuple[float, float] | None = None
    max_count: int = 8

    def __post_init__(self):
        if self.quantity not in HISTOGRAM_QUANTITIES:
            raise InvalidInputError(f"unknown histogram quantity {self.quantity!r}; choose from "
                                    f"{sorted(HISTOGRAM_QUANTITIES)}")
        if self.quantity == "strongest_force_position":
            return
        bins = self.bins
        if bins is None and self.quantity in _COUNTS:
            bins = 16
            object.__setattr__(self, "bins", bins)
        if self.range is None and self.quantity in _COUNTS:
            object.__setattr__(self, "range", (-0.5, bins - 0.5))
        if self.range is None and self.quantity == "bridges_vs_area_fraction":
            object.__setattr__(self, "range", (0.0, 1.0))
        if bins is None or isinstance(bins, bool) or not isinstance(bins, int) or bins <= 0:
            raise InvalidInputError(f"Histogram({self.quantity!r}).bins must be a number of bins "
                                    f"> 0, got {self.bins!r}")
        if self.range is None:
            raise InvalidInputError(f"Histogram({self.quantity!r}) needs range=(lo, hi)")
        lo, hi = (_finite(v, f"Histogram({self.quantity!r}).range") for v in self.range)
        if not hi > lo:
            raise InvalidInputError(f"Histogram({self.quantity!r}).range must have hi > lo, got "
                                    f"{self.range!r}")
        object.__setattr__(self, "range", (lo, hi))
        if isinstance(self.max_count, bool) or not isinstance(self.max_count, int) \
                or self.max_count < 0:
            raise InvalidInputError("Histogram.max_count must be an integer >= 0")

    @property
    def name(self) -> str:
        return f"histogram_{self.quantity}"

    def edges(self, bins: Bins, boundary) -> np.ndarray:
        if self.quantity == "strongest_force_position":
            c = bins.centers(boundary)
            w = bins.bin_width(boundary)
            return np.append(c - 0.5 * w, c[-1] + 0.5 * w)
        return np.linspace(self.range[0], self.range[1], self.bins + 1)


def _count_into(values, weight, lo, hi, nbins):
    """(counts per bin, count outside [lo, hi)) of ``values`` with 0/1 ``weight``."""
    u = (values - lo) / (hi - lo) * nbins
    inside = (u >= 0) & (u < nbins)
    idx = jnp.where(inside, jnp.floor(u).astype(jnp.int32), nbins)
    counts = jnp.zeros(nbins + 1, weight.dtype).at[idx.ravel()].add(weight.ravel())
    return counts[:nbins], counts[nbins]


def _histogram_raw(h: Histogram, s: Sample):
    q = h.quantity
    if q == "strongest_force_position":
        pairs = s.pairs
        f = pairs["repulsion"]
        k = jnp.argmax(f.ravel())
        g = pairs["geometry"]
        n = s.state.n
        i = k % n
        j = g.partner.ravel()[k]
        pos = s.state.position
        # the pair's midpoint along the axis (minimum image)
        a = s.bins.axis
        d = s.scene.boundary.displacement(pos[j][None], pos[i][None])[0]
        mid = pos[i, a] + 0.5 * d[a]
        b = s.bins.index(s.scene.boundary, mid)
        any_force = (jnp.max(f) > 0).astype(s.dtype)
        counts = jnp.zeros(s.nbins, s.dtype).at[b].add(any_force)
        return {"counts": counts, "outside": 1.0 - any_force}
    lo, hi = h.range
    if q in _COUNTS:
        values = s.bridges_per_disk if q == "bridges_per_disk" else s.contacts_per_disk
        counts, outside = _count_into(values, s.mobile, lo, hi, h.bins)
    elif q == "bridges":
        total = jnp.sum(s.bridges_per_disk) / 2
        counts, outside = _count_into(total[None], jnp.ones(1, s.dtype), lo, hi, h.bins)
    elif q == "repulsive_force":
        p = s.pairs
        counts, outside = _count_into(p["repulsion"], p["touching"].astype(s.dtype), lo, hi,
                                      h.bins)
    elif q in ("bridge_force", "bridge_separation"):
        p = s.pairs
        values = p["bridge_force"] if q == "bridge_force" else p["separation"]
        counts, outside = _count_into(values, p["bridged"].astype(s.dtype), lo, hi, h.bins)
    else:  # bridges_vs_area_fraction
        area = s.binned(jnp.pi * s.state.radius**2 * s.mobile) / s.bins.bin_area(
            s.scene.boundary)
        local = area[jnp.minimum(s.bin, s.nbins - 1)]
        u = (local - lo) / (hi - lo) * h.bins
        col = jnp.clip(s.bridges_per_disk, 0, h.max_count).astype(jnp.int32)
        inside = (u >= 0) & (u < h.bins) & (s.bridges_per_disk <= h.max_count)
        row = jnp.where(inside, jnp.floor(u).astype(jnp.int32), h.bins)
        grid = jnp.zeros((h.bins + 1, h.max_count + 1), s.dtype).at[row, col].add(s.mobile)
        counts = grid[: h.bins]
        outside = jnp.sum(grid[h.bins])
    return {"counts": counts, "outside": outside}


# --------------------------------------------------------------------------- the average


@dataclass(frozen=True)
class Autocorrelation:
    """The autocorrelation over lags 0..``max_lag`` samples of a scalar quantity (``bridges``:
    the number of capillary bridges, Fig. 3.13), accumulated in the loop from a ring of the last
    ``max_lag`` samples carried from chunk to chunk."""

    quantity: str = "bridges"
    max_lag: int = 20

    def __post_init__(self):
        if self.quantity not in ("bridges", "kinetic_energy", "downhill_velocity"):
            raise InvalidInputError("Autocorrelation.quantity must be 'bridges', "
                                    "'kinetic_energy' or 'downhill_velocity'")
        _positive_int(self.max_lag, "Autocorrelation.max_lag")

    @property
    def name(self) -> str:
        return f"autocorrelation_{self.quantity}"


@dataclass(frozen=True)
class Average:
    """Time averages of a run, passed beside the scene: ``quantities`` (keys of
    ``QUANTITIES``) sampled every ``sample_every`` steps, averaged over windows of ``window``
    steps split into ``blocks`` blocks (the standard error of a window's mean is the standard
    deviation of its block means over sqrt(blocks)). ``bins``: the profile bins; ``histograms``:
    :class:`Histogram` distributions; ``autocorrelation``: an :class:`Autocorrelation`."""

    quantities: tuple[str, ...] = ()
    sample_every: int = 10
    window: int = 10_000
    blocks: int = 10
    bins: Bins = Bins()
    histograms: tuple[Histogram, ...] = ()
    autocorrelation: Autocorrelation | None = None
    functions: tuple = ()

    def __post_init__(self):
        names = (self.quantities,) if isinstance(self.quantities, str) else tuple(self.quantities)
        unknown = [n for n in names if n not in QUANTITIES]
        if unknown:
            raise InvalidInputError(f"Average: unknown quantity(ies) {unknown}; choose from "
                                    f"{sorted(QUANTITIES)}")
        if len(set(names)) != len(names):
            raise InvalidInputError(f"Average: a quantity is named twice in {names}")
        object.__setattr__(self, "quantities", names)
        object.__setattr__(self, "functions", observables.user_observables(
            self.functions, set(QUANTITIES) | set(names), "Average"))
        se = _positive_int(self.sample_every, "Average.sample_every")
        window = _positive_int(self.window, "Average.window")
        if isinstance(self.blocks, bool) or not isinstance(self.blocks, int) or self.blocks < 2:
            raise InvalidInputError(f"Average.blocks must be an integer >= 2 (the standard error "
                                    f"needs two blocks), got {self.blocks!r}")
        if window % (se * self.blocks):
            raise InvalidInputError(
                f"Average.window ({window} steps) must be a whole number of blocks of whole "
                f"samples: a multiple of blocks x sample_every = {self.blocks * se}")
        if not isinstance(self.bins, Bins):
            raise InvalidInputError("Average.bins must be a wetjax.Bins")
        hist = (self.histograms,) if isinstance(self.histograms, Histogram) else tuple(
            self.histograms)
        if not all(isinstance(h, Histogram) for h in hist):
            raise InvalidInputError("Average.histograms must be wetjax.Histogram objects")
        if len({h.quantity for h in hist}) != len(hist):
            raise InvalidInputError("Average.histograms: a quantity is histogrammed twice")
        object.__setattr__(self, "histograms", hist)
        if self.autocorrelation is not None and not isinstance(self.autocorrelation,
                                                               Autocorrelation):
            raise InvalidInputError("Average.autocorrelation must be a wetjax.Autocorrelation")
        if not (names or hist or self.autocorrelation or self.functions):
            raise InvalidInputError("Average: name at least one quantity, function, histogram "
                                    "or autocorrelation")

    @property
    def direct(self) -> list[str]:
        """The names averaged directly (mean, error and sample standard deviation)."""
        return ([n for n in self.quantities if QUANTITIES[n].direct]
                + [f.name for f in self.functions])

    @property
    def samples_per_block(self) -> int:
        return self.window // self.blocks // self.sample_every

    @property
    def names(self) -> list[str]:
        out = (list(self.quantities) + [f.name for f in self.functions]
               + [h.name for h in self.histograms])
        if self.autocorrelation is not None:
            out.append(self.autocorrelation.name)
        return out

    def check(self, scene: Scene, steps: int | None = None) -> None:
        """Raise where the average does not fit the scene (or a run of ``steps`` steps)."""
        wet = scene.bridges is not None
        need_wet = [n for n in self.quantities if QUANTITIES[n].wet_only]
        need_wet += [f.name for f in self.functions if f.wet_only]
        need_wet += [h.name for h in self.histograms if HISTOGRAM_QUANTITIES[h.quantity][1]]
        if self.autocorrelation is not None and self.autocorrelation.quantity == "bridges":
            need_wet.append(self.autocorrelation.name)
        if need_wet and not wet:
            raise InvalidInputError(f"Average: {need_wet} need a wet scene (bridges is None)")
        if any(n in PROFILES for n in self.quantities) or any(
                h.quantity in ("bridges_vs_area_fraction", "strongest_force_position")
                for h in self.histograms):
            self.bins.length(scene.boundary)  # raises for an axis without a length
        if "wall_pressure" in self.quantities and scene.boundary.top_wall is None:
            raise InvalidInputError("Average: wall_pressure needs a channel with a top wall")
        if "wall_pressure" in self.quantities and scene.boundary.reflects:
            raise InvalidInputError(
                "Average: wall_pressure reads the soft wall's force; a kinematic wall "
                f"({scene.boundary.wall!r}) exerts none: read S_yy of profile_stress at the top")
        if "floor_force" in self.quantities and scene.boundary.periodic_y:
            raise InvalidInputError("Average: floor_force needs a boundary open in y (a "
                                    "channel on a floor of immobile disks)")
        if any(n in NEEDS_X_BINS for n in self.quantities) and self.bins.axis != 0:
            raise InvalidInputError("Average: delta_vy (eq. 4.2) compares x-bins: use "
                                    "Bins(axis=0)")
        if steps is not None and steps < self.window:
            raise InvalidInputError(f"Average.window ({self.window} steps) is longer than the run "
                                    f"({steps} steps): no window would finish")

    def context(self, scene: Scene) -> dict:
        box = scene.boundary
        ctx = {"area": box.area, "bins": self.bins}
        try:
            ctx.update(bin_area=self.bins.bin_area(box), bin_width=self.bins.bin_width(box),
                       periodic=self.bins.periodic(box), centers=self.bins.centers(box))
        except InvalidInputError:
            pass
        return ctx


def sample_raw(scene: Scene, average: Average, state, params, previous: Clock) -> dict:
    """The raw arrays of one sample: {name: {part: array}} (on the device)."""
    s = Sample(scene, state, params, average.bins, previous,
               binned_stress="profile_stress" in average.quantities)
    out = {name: QUANTITIES[name].raw(s) for name in average.quantities}
    for user in average.functions:
        out[user.name] = {"value": jnp.asarray(user.fn(scene, state, params), s.dtype)}
    for h in average.histograms:
        out[h.name] = _histogram_raw(h, s)
    return out


def _scalar_of(name: str, state, scene: Scene, params) -> jax.Array:
    s = Sample(scene, state, params, Bins(), clock_of(state))
    if name == "bridges":
        return jnp.sum(s.bridges_per_disk) / 2
    if name == "kinetic_energy":
        return _kinetic_energy(s)
    return s.drift[0]


def empty_ring(average: Average, dtype, batch: int | None):
    """The autocorrelation ring at the start of a run: (values, how many are filled)."""
    if average.autocorrelation is None:
        return None
    lags = average.autocorrelation.max_lag
    shape = (lags,) if batch is None else (batch, lags)
    filled = jnp.zeros(() if batch is None else (batch,), jnp.int32)
    return jnp.zeros(shape, dtype), filled


def _autocorrelation_raw(ring, x):
    """Raw sums of one sample for lags 0..L: x_t x_{t-k}, x_t, x_{t-k}, squares, validity."""
    values, filled = ring
    lags = values.shape[-1]
    past = jnp.concatenate([x[None], values])  # lag 0..L: x_t, x_{t-1}, ...
    valid = (jnp.arange(lags + 1) <= filled).astype(x.dtype)
    raw = {"xy": valid * x * past, "x": valid * x, "y": valid * past,
           "xx": valid * x * x, "yy": valid * past * past, "valid": valid}
    new_ring = (jnp.concatenate([x[None], values[:-1]]), jnp.minimum(filled + 1, lags))
    return raw, new_ring


def _autocorrelation_finish(m, c):
    valid = np.where(m["valid"] > 0, m["valid"], np.nan)
    mx, my = m["x"] / valid, m["y"] / valid
    cov = m["xy"] / valid - mx * my
    var = np.sqrt(np.maximum(m["xx"] / valid - mx**2, 0) * np.maximum(m["yy"] / valid - my**2, 0))
    return cov / np.where(var > 0, var, np.nan)


def finish(average: Average, name: str, means: dict, context: dict):
    """The reported value of ``name`` from the mean raw arrays of a window or block."""
    if name in QUANTITIES:
        return QUANTITIES[name].finish(means, context)
    if any(f.name == name for f in average.functions):
        return means["value"]
    if average.autocorrelation is not None and name == average.autocorrelation.name:
        return _autocorrelation_finish(means, context)
    return means["counts"]  # a histogram: mean counts per sample


# --------------------------------------------------------------------------- in the loop


def _with_squares(average: Average, raw: dict) -> dict:
    """What a sample adds: the raw arrays and the squares of the directly averaged values."""
    return {"sums": raw, "squares": {n: raw[n]["value"] ** 2 for n in average.direct}}


class FlatLayout(NamedTuple):
    """How one sample's arrays sit in the flat accumulator row (all of them in one vector, so
    a sample is one dynamic-slice update instead of a few per array)."""

    treedef: Any
    shapes: tuple
    sizes: tuple

    def flatten(self, tree, dtype) -> jax.Array:
        leaves = jax.tree_util.tree_leaves(tree)
        return jnp.concatenate([jnp.ravel(jnp.asarray(x, dtype)) for x in leaves]
                               + [jnp.ones(1, dtype)])  # the last entry counts samples

    def unflatten(self, rows) -> dict:
        """{"sums", "squares", "count"} with the leading slot axis of ``rows``."""
        lead = rows.shape[:-1]
        out, start = [], 0
        for shape, size in zip(self.shapes, self.sizes, strict=True):
            out.append(rows[..., start:start + size].reshape(lead + shape))
            start += size
        tree = jax.tree_util.tree_unflatten(self.treedef, out)
        return {**tree, "count": jnp.round(rows[..., start]).astype(jnp.int32)}


def _raw_with_ring(scene, average, state, params, previous, ring):
    raw = sample_raw(scene, average, state, params, previous)
    if average.autocorrelation is not None:
        x = _scalar_of(average.autocorrelation.quantity, state, scene, params)
        raw[average.autocorrelation.name], ring = _autocorrelation_raw(ring, x)
    return raw, ring


def make_sampler(scene: Scene, average: Average, layout: FlatLayout):
    """``sampler(acc, ring, state, params, previous, slot) -> (acc, ring)``: add one sample of
    ``state`` to row ``slot`` of the flat accumulators (:func:`empty_accumulators`)."""

    def sampler(acc, ring, state, params, previous, slot):
        raw, ring = _raw_with_ring(scene, average, state, params, previous, ring)
        row = layout.flatten(_with_squares(average, raw), acc.dtype)
        current = jax.lax.dynamic_index_in_dim(acc, slot, 0, keepdims=False)
        return jax.lax.dynamic_update_index_in_dim(acc, current + row, slot, 0), ring

    return sampler


def empty_accumulators(scene: Scene, average: Average, state, params, n_slots: int, ring):
    """(zero flat accumulators of ``n_slots`` rows, their :class:`FlatLayout`), shaped by
    tracing one sample of ``state`` (unbatched; XLA drops the unused computation; eval_shape
    would compare the neighbour list's static fields, one of which jax-md keeps as an array).
    Counts ride in the rows in floating point: exact up to 2**24 samples per block in float32."""
    raw, _ = _raw_with_ring(scene, average, state, params, clock_of(state), ring)
    leaves, treedef = jax.tree_util.tree_flatten(_with_squares(average, raw))
    shapes = tuple(tuple(jnp.shape(x)) for x in leaves)
    sizes = tuple(int(np.prod(sh)) for sh in shapes)
    layout = FlatLayout(treedef, shapes, sizes)
    return jnp.zeros((n_slots, sum(sizes) + 1), state.time.dtype), layout


def slots_in_chunk(average: Average, samples: int) -> int:
    """How many blocks a chunk of ``samples`` samples can touch (at any alignment)."""
    spb = average.samples_per_block
    return min(samples, (samples - 1) // spb + 2)


# --------------------------------------------------------------------------- on the host


class Averages:
    """The finished windows of a run (host arrays; leading axes [replica,] window).

    ``mean[name]``, ``error[name]`` (standard error of the mean from the block averages) and,
    for directly averaged quantities, ``std[name]`` (standard deviation of the samples);
    ``time_start``/``time_end``/``step_start``/``step_end`` per window; ``centers``: the profile
    bin centres; ``edges[name]``: histogram bin edges; ``blocks[name]``: the block values
    (``keep_blocks``)."""

    def __init__(self, average: Average, context: dict, batched: bool):
        self.average, self.context, self.batched = average, context, batched
        self.mean: dict[str, np.ndarray] = {}
        self.error: dict[str, np.ndarray] = {}
        self.std: dict[str, np.ndarray] = {}
        self.block_values: dict[str, np.ndarray] = {}
        self.time_start = self.time_end = np.zeros(0)
        self.step_start = self.step_end = np.zeros(0, np.int64)
        self.centers = context.get("centers")
        self.edges: dict[str, np.ndarray] = {}

    @property
    def windows(self) -> int:
        return int(np.shape(self.step_end)[-1]) if np.size(self.step_end) else 0

    def __len__(self) -> int:
        return self.windows

    def __repr__(self) -> str:
        return (f"Averages({self.windows} window(s) of {self.average.window} steps: "
                f"{', '.join(self.mean) or 'nothing'})")

    def _axis(self) -> int:
        return 1 if self.batched else 0

    def extend(self, other: Averages) -> None:
        """Append the windows of ``other`` (the same average, later windows)."""
        ax = self._axis()
        for field_name in ("time_start", "time_end", "step_start", "step_end"):
            mine, theirs = getattr(self, field_name), getattr(other, field_name)
            setattr(self, field_name, theirs if not np.size(mine) else
                    np.concatenate([mine, theirs], axis=ax))
        for store in ("mean", "error", "std", "block_values"):
            mine, theirs = getattr(self, store), getattr(other, store)
            for k, v in theirs.items():
                mine[k] = v if k not in mine else np.concatenate([mine[k], v], axis=ax)
        self.edges.update(other.edges)

    def window(self, k: int) -> dict:
        """The values of window ``k`` (negative counts from the end): {name: (mean, error)}."""
        ax = self._axis()
        return {n: (np.take(self.mean[n], k, axis=ax), np.take(self.error[n], k, axis=ax))
                for n in self.mean}

    def distribution(self, name: str, k: int = -1) -> tuple[np.ndarray, np.ndarray]:
        """(probability density, edges) of histogram ``name`` in window ``k`` (normalised over
        the counted values inside the range)."""
        counts = np.take(self.mean[name], k, axis=self._axis())
        edges = self.edges[name]
        total = np.sum(counts, axis=-1, keepdims=True) if counts.ndim <= 2 else np.sum(counts)
        width = np.diff(edges)
        return counts / np.where(total > 0, total, 1.0) / width, edges

    def to_dict(self) -> dict:
        """JSON-ready lists (NaN becomes None)."""
        def clean(a):  # NaN (an empty bin) becomes null below
            return np.asarray(a, float).tolist()
        out = {"window_steps": self.average.window, "blocks": self.average.blocks,
               "sample_every": self.average.sample_every,
               "time_start": clean(self.time_start), "time_end": clean(self.time_end),
               "mean": {k: clean(v) for k, v in self.mean.items()},
               "error": {k: clean(v) for k, v in self.error.items()},
               "std": {k: clean(v) for k, v in self.std.items()}}
        if self.centers is not None:
            out["bin_centers"] = clean(self.centers)
        out["edges"] = {k: clean(v) for k, v in self.edges.items()}
        import json
        return json.loads(json.dumps(out).replace("NaN", "null"))


class Averager:
    """Host side of an :class:`Average` during one run: the open blocks' sums, the windows
    finished so far and the autocorrelation ring. ``origin_step``/``origin_time``: where the
    averaging began (the run's first step); ``dt``: the time step (scalar or per replica)."""

    def __init__(self, scene: Scene, average: Average, origin_step: int, origin_time,
                 dt, batch: int | None):
        self.scene, self.average = scene, average
        self.origin_step = int(origin_step)
        self.origin_time = np.asarray(origin_time, float)
        self.dt = np.asarray(dt, float)
        self.batch = batch
        self.context = average.context(scene)
        self.open: dict[int, dict] = {}  # block -> {"sums", "squares", "count"} (host, float64)
        self.ring = None
        self.done_blocks: dict[int, dict] = {}  # finished blocks of the open window
        self.finished = Averages(average, self.context, batch is not None)
        self._fresh: list[Averages] = []

    def chunk_arguments(self, step: int) -> tuple[int, int]:
        """(number of samples before the chunk starting at ``step``, its first block)."""
        done = (step - self.origin_step) // self.average.sample_every
        return done, done // self.average.samples_per_block

    def add(self, accumulators: dict, first_block: int) -> Averages | None:
        """Add a chunk's per-slot sums; returns the windows this chunk finished (or None)."""
        acc = jax.device_get(accumulators)
        count = np.asarray(acc["count"])
        if self.batch is not None:  # the sample count is the same for every replica
            count = count[0]
        spb = self.average.samples_per_block
        ax = 1 if self.batch is not None else 0
        for k in range(count.shape[0]):
            if count[k] == 0:
                continue
            b = first_block + k
            take = lambda a, k=k: np.take(np.asarray(a, float), k, axis=ax)  # noqa: E731
            part = {"sums": jax.tree_util.tree_map(take, acc["sums"]),
                    "squares": {n: take(v) for n, v in acc["squares"].items()},
                    "count": int(count[k])}
            if b in self.open:
                o = self.open[b]
                o["sums"] = jax.tree_util.tree_map(np.add, o["sums"], part["sums"])
                o["squares"] = {n: o["squares"][n] + part["squares"][n] for n in o["squares"]}
                o["count"] += part["count"]
            else:
                self.open[b] = part
            if self.open[b]["count"] == spb:
                self.done_blocks[b] = self.open.pop(b)
        return self._finish_windows()

    def _finish_windows(self) -> Averages | None:
        nb = self.average.blocks
        made = []
        while True:
            w = min(self.done_blocks) // nb if self.done_blocks else None
            if w is None or not all(w * nb + j in self.done_blocks for j in range(nb)):
                break
            blocks = [self.done_blocks.pop(w * nb + j) for j in range(nb)]
            made.append((w, blocks))
        if not made:
            return None
        out = Averages(self.average, self.context, self.batch is not None)
        ax = 1 if self.batch is not None else 0
        spb = self.average.samples_per_block
        per_window = [self._window(w, blocks, spb) for w, blocks in made]
        for store in ("mean", "error", "std", "block_values"):
            getattr(out, store).update({
                n: np.stack([pw[store][n] for pw in per_window], axis=ax)
                for n in per_window[0][store]})
        steps = self.average.window
        w_idx = np.asarray([w for w, _ in made])
        start = self.origin_step + w_idx * steps
        end = start + steps
        out.step_start, out.step_end = start, end
        t0 = self.origin_time[..., None] if self.batch is not None else self.origin_time
        dt = self.dt[..., None] if (self.batch is not None and self.dt.ndim) else self.dt
        out.time_start = t0 + (start - self.origin_step) * dt
        out.time_end = t0 + (end - self.origin_step) * dt
        if self.batch is not None:
            out.step_start = np.broadcast_to(start, (self.batch, len(made))).copy()
            out.step_end = np.broadcast_to(end, (self.batch, len(made))).copy()
            out.time_start = np.broadcast_to(out.time_start, (self.batch, len(made))).copy()
            out.time_end = np.broadcast_to(out.time_end, (self.batch, len(made))).copy()
        for h in self.average.histograms:
            out.edges[h.name] = h.edges(self.average.bins, self.scene.boundary) \
                if h.quantity != "strongest_force_position" or "centers" in self.context \
                else None
        self.finished.extend(out)
        self._fresh.append(out)
        return out

    def _window(self, w: int, blocks: list[dict], spb: int) -> dict:
        """mean, error, std and block values of one window from its blocks' sums."""
        ctx = self.context
        res = {"mean": {}, "error": {}, "std": {}, "block_values": {}}
        nb = len(blocks)
        for name in self.average.names:
            block_means = [jax.tree_util.tree_map(lambda a: a / spb, b["sums"][name])
                           for b in blocks]
            window_means = jax.tree_util.tree_map(lambda *a: sum(a) / nb, *block_means)
            values = np.stack([np.asarray(finish(self.average, name, m, ctx), float)
                               for m in block_means])
            res["mean"][name] = np.asarray(finish(self.average, name, window_means, ctx), float)
            res["error"][name] = np.std(values, axis=0, ddof=1) / np.sqrt(nb)
            res["block_values"][name] = np.moveaxis(values, 0, 1 if self.batch is not None
                                                    else 0)
            if name in self.average.direct:
                sq = sum(b["squares"][name] for b in blocks) / (nb * spb)
                mean = window_means["value"]
                res["std"][name] = np.sqrt(np.maximum(sq - mean**2, 0.0))
        return res

    def pop_fresh(self) -> Averages | None:
        """The windows finished since the last call (for streaming outputs), or None."""
        if not self._fresh:
            return None
        out = self._fresh[0]
        for more in self._fresh[1:]:
            out.extend(more)
        self._fresh = []
        return out

    def pack(self) -> dict:
        """Everything needed to continue (open blocks, the ring, the origin) as JSON-ready
        lists; floats round-trip exactly through JSON (shortest repr)."""
        def block(v, done):
            return {"count": v["count"], "done": done,
                    "sums": {n: {k: np.asarray(a).tolist() for k, a in parts.items()}
                             for n, parts in v["sums"].items()},
                    "squares": {n: np.asarray(a).tolist() for n, a in v["squares"].items()}}
        blocks = {str(k): block(v, False) for k, v in self.open.items()}
        blocks.update({str(k): block(v, True) for k, v in self.done_blocks.items()})
        ring = None if self.ring is None else [np.asarray(self.ring[0]).tolist(),
                                               np.asarray(self.ring[1]).tolist()]
        return {"blocks": blocks, "ring": ring, "origin_step": self.origin_step,
                "origin_time": self.origin_time.tolist(), "dt": self.dt.tolist()}

    def restore(self, packed: dict) -> None:
        """Continue from :meth:`pack`'s output (a resumed job)."""
        self.open, self.done_blocks = {}, {}
        for k, v in packed["blocks"].items():
            entry = {"count": int(v["count"]),
                     "sums": {n: {p: np.asarray(a, float) for p, a in parts.items()}
                              for n, parts in v["sums"].items()},
                     "squares": {n: np.asarray(a, float) for n, a in v["squares"].items()}}
            (self.done_blocks if v["done"] else self.open)[int(k)] = entry
        ring = packed["ring"]
        if ring is not None:
            dtype = jnp.float64 if self.scene.state_dtype == "float64" else jnp.float32
            self.ring = (jnp.asarray(ring[0], dtype), jnp.asarray(ring[1], jnp.int32))
        self.origin_step = int(packed["origin_step"])
        self.origin_time = np.asarray(packed["origin_time"], float)
        self.dt = np.asarray(packed["dt"], float)
