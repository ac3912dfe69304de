"""What a sample of a time average measures, on the device: the profile bins, one sample's
lazily evaluated view of the state (:class:`Sample`), the quantities (:data:`QUANTITIES`: raw
sums per sample and the finish that turns a window's mean sums into the value), histograms and
the autocorrelation. Conventions: :mod:`wetjax.sim.averaging`."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ...errors import InvalidInputError
from ...model import bridges as bridge_ops
from ...model.scene import Scene
from .. import observables

if TYPE_CHECKING:
    pass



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
            from ..evaluate import evaluate_state  # the step's modules, loaded on first use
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
                from ..layouts import slot_major
                bridged = slot_major(self.state.bridges) & once
                s = g.r - g.contact
                radius_i = self.state.radius[None, :]
                from ..neighbors import gather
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
            from ..neighbors import slot_sum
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
    magnitude, _ = s.scene.repulsion.pair(box.wall_height(s.params) - st.position[:, 1],
                                          st.radius, st.radius, s.params)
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
    top = box.wall_height(s.params)  # None without a top wall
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


def sample_raw(scene: Scene, average, state, params, previous: Clock) -> dict:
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


def empty_ring(average, dtype, batch: int | None):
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


def finish(average, name: str, means: dict, context: dict):
    """The reported value of ``name`` from the mean raw arrays of a window or block."""
    if name in QUANTITIES:
        return QUANTITIES[name].finish(means, context)
    if any(f.name == name for f in average.functions):
        return means["value"]
    if average.autocorrelation is not None and name == average.autocorrelation.name:
        return _autocorrelation_finish(means, context)
    return means["counts"]  # a histogram: mean counts per sample
