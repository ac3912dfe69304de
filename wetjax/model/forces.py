"""Force laws as small pure functions of pair geometry (thesis sections 1.2.2, 1.2.3, eqs. 1.1,
1.5, 4.1, 4.3).

Conventions: ``r`` is the centre distance, ``contact = Ri + Rj``, the overlap is
``delta = contact - r`` and the surface separation is ``s = r - contact = -delta``. A repulsion law
returns the repulsive force magnitude along ``e_ij = (r_i - r_j) / r`` (force on i) and the pair
energy; a bridge law returns the attractive magnitude and the bridge energy. All laws are frozen
dataclasses: hashable, so a scene that names them is a static jit argument, and their exponents
are Python numbers, so integer and half-integer exponents never pay for a general ``pow``.

Each kind of law has an abstract base (:class:`RepulsionLaw`, :class:`BridgeLaw`,
:class:`BodyForce`) naming the methods the engine calls; the engine dispatches on those methods
only, so a law of the user's own is a subclass (a frozen dataclass) passed to the Scene, with no
list to edit here.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ..errors import InvalidInputError


def static_power(x: jax.Array, exponent: float) -> jax.Array:
    """``x ** exponent`` for x >= 0, with multiplications and one sqrt where the exponent allows.

    Integer exponents use ``lax.integer_pow``; half-integers use ``sqrt``; anything else falls back
    to ``jnp.power``. The exponent is a Python float, fixed at trace time.
    """
    twice = 2.0 * exponent
    if float(exponent).is_integer():
        return jax.lax.integer_pow(x, int(exponent))
    if twice.is_integer() and twice > 0:
        return jax.lax.integer_pow(x, int(exponent - 0.5)) * jnp.sqrt(x)
    return jnp.power(x, exponent)


def _safe_positive(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mask ``x > 0`` and a copy of x that is 1 where the mask is false (keeps gradients finite)."""
    positive = x > 0
    return positive, jnp.where(positive, x, 1.0)


# --------------------------------------------------------------------------- repulsion laws


class RepulsionLaw(abc.ABC):
    """What the engine asks of a repulsion law (subclass it as a frozen dataclass).

    ``pair`` is traced in the step; the other methods run on the host (the time-step guard, the
    start checks, the quasi-static solvers)."""

    @property
    def range_factor(self) -> float:
        """Interaction range in units of the contact distance Ri + Rj (the neighbour cutoff)."""
        return 1.0

    @property
    def singular_at_contact(self) -> bool:
        """Whether dF/d(delta) diverges at contact onset (gradients and Hessians through new
        contacts blow up; :meth:`regularized` removes it)."""
        return False

    def regularized(self) -> RepulsionLaw:
        """The law with a finite stiffness at contact onset (itself when it has one)."""
        return self

    @abc.abstractmethod
    def pair(self, r, contact, reduced_radius, params):
        """(repulsive force magnitude along e_ij, pair energy) at centre distance ``r``."""

    @abc.abstractmethod
    def stiffness_at(self, overlap, reduced_radius, params):
        """dF/d(delta) at an overlap (host floats; the time-step guard)."""

    def onset_stiffness(self, reduced_radius, params):
        """The stiffness a contact starts with (FIRE's step for laws softer at onset)."""
        return 0.0

    def overlap_for_force(self, force, reduced_radius, params):
        """The overlap at which the law pushes with ``force`` (0: not a power law)."""
        return 0.0

    @abc.abstractmethod
    def overlap_for_energy(self, energy, reduced_radius, params):
        """The overlap that stores ``energy`` (the guard's collision depth)."""


@dataclass(frozen=True)
class Spring(RepulsionLaw):
    """Spring family ``F = eps delta**alpha``, ``eps = A Ri Rj / (Ri + Rj)`` (section 1.2.2).

    alpha = 0.5: non-linear spring, 1: linear spring, 1.5: Hertz; any positive float works.
    Energy ``U = eps delta**(alpha+1) / (alpha+1)``. ``A`` is ``Params.stiffness``.

    ``onset`` > 0 (a length) regularises the start of the contact for gradients: below
    ``delta = onset`` the force rises linearly, ``F = eps onset**(alpha-1) delta``, continuous
    with the power law above (energy continuous too). For alpha < 1 the unregularised stiffness
    dF/d(delta) diverges at contact, and so do derivatives through runs that make contacts;
    ``onset = 1e-6`` changes forces only at overlaps below 1e-6 (``"nonlinear_spring_smooth"``).
    """

    alpha: float = 1.5
    onset: float = 0.0

    def __post_init__(self):
        alpha, onset = self.alpha, self.onset
        if not (isinstance(alpha, int | float) and math.isfinite(alpha) and alpha > 0):
            raise InvalidInputError(f"Spring alpha must be a finite number > 0, got {alpha!r}")
        if not (isinstance(onset, int | float) and math.isfinite(onset) and onset >= 0):
            raise InvalidInputError(f"Spring onset must be a finite length >= 0, got {onset!r}")

    @property
    def singular_at_contact(self) -> bool:
        return self.alpha < 1 and self.onset <= 0

    def regularized(self) -> Spring:
        """A linear start below an overlap of 1e-6 for alpha < 1 (forces change only there)."""
        return Spring(self.alpha, onset=1e-6) if self.singular_at_contact else self

    def onset_stiffness(self, reduced_radius, params):
        """alpha < 1: the stiffness at ``onset`` (the largest the law has); else 0."""
        return self.stiffness_at(self.onset, reduced_radius, params) if self.alpha < 1 else 0.0

    def pair(self, r, contact, reduced_radius, params):
        """(repulsive force magnitude, energy) of a pair at centre distance r."""
        positive, delta = _safe_positive(contact - r)
        eps = params.stiffness * reduced_radius
        if self.onset > 0:
            d0 = self.onset
            linear = delta < d0
            power_delta = jnp.where(linear, d0, delta)
            power = eps * static_power(power_delta, self.alpha)
            slope = eps * d0 ** (self.alpha - 1.0)
            force = jnp.where(linear, slope * delta, power)
            offset = eps * d0 ** (self.alpha + 1.0) * (0.5 - 1.0 / (self.alpha + 1.0))
            energy = jnp.where(linear, 0.5 * slope * delta * delta,
                               power * power_delta / (self.alpha + 1.0) + offset)
            return jnp.where(positive, force, 0.0), jnp.where(positive, energy, 0.0)
        force = eps * static_power(delta, self.alpha)
        energy = force * delta / (self.alpha + 1.0)
        return jnp.where(positive, force, 0.0), jnp.where(positive, energy, 0.0)

    def stiffness_at(self, overlap, reduced_radius, params):
        """dF/d(delta) at a given overlap (for the time-step guard)."""
        eps = params.stiffness * reduced_radius
        if self.onset > 0:  # the linear start caps the alpha < 1 stiffness
            overlap = max(overlap, self.onset) if self.alpha < 1 else overlap
        return self.alpha * eps * overlap ** (self.alpha - 1.0)

    def overlap_for_force(self, force, reduced_radius, params):
        """The overlap at which the law pushes with ``force``."""
        eps = params.stiffness * reduced_radius
        return (force / eps) ** (1.0 / self.alpha)

    def overlap_for_energy(self, energy, reduced_radius, params):
        """The overlap that stores ``energy``."""
        eps = params.stiffness * reduced_radius
        return ((self.alpha + 1.0) * energy / eps) ** (1.0 / (self.alpha + 1.0))


@dataclass(frozen=True)
class Schulz(RepulsionLaw):
    """Schulz potential (section 1.2.2, ref. [11]): for ``xi = r/(Ri+Rj) <= xi0``,
    ``U = eps (xi**-13 - (xi - 1) xi0**-13 / (xi0 - 1))``, ``eps = Params.energy_scale``.

    Deviation from the printed text: the thesis prints ``+ (xi - 1) ...``, which leaves U(xi0) =
    2 xi0**-13 != 0 and would inject energy at every crossing of the cutoff; the minus sign makes
    U continuous (zero) at xi0, leaving the force step of a repulsive-spring term there.
    """

    xi0: float = 1.05

    @property
    def range_factor(self) -> float:
        return self.xi0

    def pair(self, r, contact, reduced_radius, params):
        xi = r / contact
        inside = xi <= self.xi0
        xi_safe = jnp.where(inside, xi, 1.0)
        slope = self.xi0**-13 / (self.xi0 - 1.0)
        inv = jax.lax.integer_pow(1.0 / xi_safe, 13)
        energy = params.energy_scale * (inv - (xi_safe - 1.0) * slope)
        force = params.energy_scale * (13.0 * inv / xi_safe + slope) / contact
        return jnp.where(inside, force, 0.0), jnp.where(inside, energy, 0.0)

    def stiffness_at(self, overlap, reduced_radius, params):
        contact = 2.0 * reduced_radius * 2.0  # monodisperse estimate: Ri + Rj = 4 Ri Rj/(Ri+Rj)
        xi = max(1.0 - overlap / contact, 0.5)
        return params.energy_scale * 182.0 * xi**-15 / contact**2

    def overlap_for_force(self, force, reduced_radius, params):
        return 0.0

    def overlap_for_energy(self, energy, reduced_radius, params):
        contact = 4.0 * reduced_radius
        # xi**-13 ~ energy/eps  ->  xi = (energy/eps)**(-1/13)
        ratio = max(energy / max(params.energy_scale, 1e-300), 1.0)
        return contact * (1.0 - ratio ** (-1.0 / 13.0))


@dataclass(frozen=True)
class LennardJones(RepulsionLaw):
    """Truncated and shifted Lennard-Jones, ``U = 4 eps ((sigma/r)**12 - (sigma/r)**6) - U(rc)``
    with ``sigma = Ri + Rj`` and ``rc = cutoff * sigma`` (used in Fig. 1.7);
    ``eps = Params.energy_scale``. Attractive between 2**(1/6) sigma and rc.
    """

    cutoff: float = 2.5

    @property
    def range_factor(self) -> float:
        return self.cutoff

    def pair(self, r, contact, reduced_radius, params):
        inside = r < self.cutoff * contact
        r_safe = jnp.where(inside, r, contact)
        x6 = jax.lax.integer_pow(contact / r_safe, 6)
        xc6 = self.cutoff**-6
        eps = params.energy_scale
        energy = 4.0 * eps * (x6 * x6 - x6) - 4.0 * eps * (xc6 * xc6 - xc6)
        force = 24.0 * eps * (2.0 * x6 * x6 - x6) / r_safe
        return jnp.where(inside, force, 0.0), jnp.where(inside, energy, 0.0)

    def stiffness_at(self, overlap, reduced_radius, params):
        contact = 4.0 * reduced_radius
        x = max(1.0 - overlap / contact, 0.5)
        return params.energy_scale * 24.0 * (26.0 * x**-14 - 7.0 * x**-8) / contact**2

    def overlap_for_force(self, force, reduced_radius, params):
        return 0.0

    def overlap_for_energy(self, energy, reduced_radius, params):
        contact = 4.0 * reduced_radius
        ratio = max(energy / max(4.0 * params.energy_scale, 1e-300), 1.0)
        return contact * (1.0 - ratio ** (-1.0 / 12.0))


REPULSION_LAWS = {
    "nonlinear_spring": lambda: Spring(0.5),
    "nonlinear_spring_smooth": lambda: Spring(0.5, onset=1e-6),
    "linear_spring": lambda: Spring(1.0),
    "hertz": lambda: Spring(1.5),
    "schulz": Schulz,
    "lennard_jones": LennardJones,
}

def _resolved(name_or_object, registry: dict, base: type, what: str, hint: str):
    """An object of ``base`` passed through, or a new one from its name in ``registry``; else
    an error naming the choices (``hint``: what else may be passed)."""
    if isinstance(name_or_object, base):
        return name_or_object
    if isinstance(name_or_object, str) and name_or_object in registry:
        return registry[name_or_object]()
    raise InvalidInputError(f"unknown {what} {name_or_object!r}; choose one of "
                            f"{sorted(registry)} {hint}")


def repulsion_law(name_or_law) -> RepulsionLaw:
    """Resolve a repulsion law from its name (see ``REPULSION_LAWS``) or pass a law through."""
    return _resolved(name_or_law, REPULSION_LAWS, RepulsionLaw, "repulsion law",
                     "or pass a RepulsionLaw (Spring, Schulz, LennardJones or a subclass of your "
                     "own)")


# --------------------------------------------------------------------------- capillary bridges

# A smoothed bridge is cut where its force has fallen to exp(-10) ~ 5e-5 of f_LB.
SMOOTH_CUTOFF_WIDTHS = 10.0


class BridgeLaw(abc.ABC):
    """What the engine asks of a capillary-bridge law (subclass it as a frozen dataclass).
    Formation at contact and rupture beyond :meth:`rupture_limit` are the engine's (the
    hysteresis of section 1.2.3); the law gives the pull while bridged."""

    @property
    def uses_radii(self) -> bool:
        """Whether the pull depends on the two radii (not only on s)."""
        return False

    @property
    def smooth(self) -> bool:
        """Whether outcomes depend smoothly on S_c (a relaxed pull; widens the cutoff)."""
        return False

    @property
    def constant_pull(self) -> bool:
        """Whether the pull is f_LB at every s up to S_c (the minimal bridge): the energy model
        of the quasi-static thresholds."""
        return False

    def rupture_limit(self, params):
        """Largest surface separation a bridge survives."""
        return params.rupture_separation

    @abc.abstractmethod
    def pair(self, s, radius_i, radius_j, params):
        """(attractive force magnitude, bridge energy) of a bridged pair at separation s."""

    @abc.abstractmethod
    def contact_force(self, params):
        """The pull at contact (the time-step guard's force scale)."""

    def rupture_energy(self, params):
        """The energy every rupture removes when it is the same for all bridges, else None (the
        step then sums each ruptured bridge's energy)."""
        return None


@dataclass(frozen=True)
class MinimalBridge(BridgeLaw):
    """Minimal capillary bridge (section 1.2.3, Fig. 1.5 right).

    Forms when two disks touch (s <= 0), pulls with the constant ``f_LB`` while bridged and
    ``s <= S_c``, ruptures when s exceeds S_c and does not re-form before the next contact.
    Bridge energy ``U = f_LB min(s, S_c)``: continuous up to the rupture, so that a rupture
    removes exactly ``f_LB S_c``.

    With ``smooth=True`` the pull is relaxed to ``f_LB sigmoid((S_c - s)/w)`` with energy
    ``f_LB (S_c - w softplus((S_c - s)/w))`` and the bridge is cut at ``S_c + 10 w``; outcomes then
    depend smoothly on S_c (w = ``Params.rupture_width``; w -> 0 recovers the exact model).
    """

    smooth: bool = False

    @property
    def constant_pull(self) -> bool:
        return not self.smooth

    def rupture_limit(self, params):
        """Largest surface separation a bridge survives."""
        if self.smooth:
            return params.rupture_separation + SMOOTH_CUTOFF_WIDTHS * params.rupture_width
        return params.rupture_separation

    def pair(self, s, radius_i, radius_j, params):
        """(attractive force magnitude, bridge energy) of a bridged pair at separation s."""
        f = params.capillary_force
        sc = params.rupture_separation
        if self.smooth:
            w = params.rupture_width
            x = (sc - s) / w
            return f * jax.nn.sigmoid(x), f * (sc - w * jax.nn.softplus(x))
        return jnp.full_like(s, 1.0) * f, f * jnp.minimum(s, sc)

    def contact_force(self, params):
        return params.capillary_force

    def rupture_energy(self, params):
        """The energy a rupture removes when it is the same for every bridge (exact model:
        ``f_LB S_c``), else None (the step then sums each ruptured bridge's energy)."""
        if self.smooth:
            return None
        return params.capillary_force * params.rupture_separation


@dataclass(frozen=True)
class SoulieBridge(BridgeLaw):
    """Distance-dependent bridge of Soulie et al. (eq. 1.1):
    ``F = pi gamma sqrt(R1 R2) (exp(a s + b) + c)`` for ``0 <= s <= S_c`` (the contact value
    while overlapping), same formation and rupture rules as the minimal bridge. The energy is the
    integral of F from contact, clipped at S_c, so a rupture removes exactly ``U(S_c)``.
    """

    @property
    def uses_radii(self) -> bool:
        return True

    def rupture_limit(self, params):
        return params.rupture_separation

    def pair(self, s, radius_i, radius_j, params):
        a, b, c = params.soulie_a, params.soulie_b, params.soulie_c
        scale = math.pi * params.surface_tension * jnp.sqrt(radius_i * radius_j)
        sp = jnp.clip(s, 0.0, params.rupture_separation)
        force = scale * (jnp.exp(a * sp + b) + c)
        stretched = scale * ((jnp.exp(a * sp + b) - jnp.exp(b)) / a + c * sp)
        contact = scale * (jnp.exp(b) + c)
        energy = jnp.where(s < 0, contact * s, stretched)
        return force, energy

    def contact_force(self, params):
        return (
            math.pi * params.surface_tension * 0.5 * (math.exp(params.soulie_b) + params.soulie_c)
        )

    def rupture_energy(self, params):
        """None: U(S_c) depends on the radii of the pair, so the step sums it per bridge."""
        return None


BRIDGE_LAWS = {
    "minimal": MinimalBridge,
    "minimal_smooth": lambda: MinimalBridge(True),
    "soulie": SoulieBridge,
}


def bridge_law(name_or_law) -> BridgeLaw | None:
    """Resolve a bridge law from its name, pass a law through, or None for a dry scene."""
    if name_or_law is None:
        return None
    return _resolved(name_or_law, BRIDGE_LAWS, BridgeLaw, "bridge law",
                     "or None (dry), or pass a BridgeLaw")


# --------------------------------------------------------------------------- dissipative forces


def normal_damping(relative_normal_velocity, contact, params):
    """Viscoelastic normal damping of eq. 4.3 on overlapping pairs: the magnitude
    ``-damping (v_i - v_j).e_ij / (Ri + Rj)`` along e_ij (force on i)."""
    return -params.damping * relative_normal_velocity / contact


def background_drag(velocity, params):
    """Background drag of eq. 1.5, ``F = -b v`` (b = ``Params.drag``)."""
    return -params.drag * velocity


# --------------------------------------------------------------------------- body forces


class BodyForce(abc.ABC):
    """What the engine asks of a body force (subclass it as a frozen dataclass): the force on
    every disk, traced in the step, and two host estimates the time-step guard reads."""

    @abc.abstractmethod
    def force(self, position, mass, params, boundary):
        """(N, 2) force on each disk."""

    def guard_force(self, layers: float, largest_mass: float, params) -> tuple[str, float]:
        """The largest force it presses a contact with ("", 0: none): ``layers`` of disks,
        the largest of mass ``largest_mass``."""
        return "", 0.0

    def guard_speed(self, height: float, length: float, smallest_mass: float,
                    params) -> tuple[float, str]:
        """The largest speed it can give a disk over the system's ``height`` (mobile disks)
        or ``length`` (the box along x), and how: (0, "") for none."""
        return 0.0, ""


@dataclass(frozen=True)
class TiltedGravity(BodyForce):
    """Gravity tilted by theta: ``F = m g (sin theta, -cos theta)``, downhill along +x
    (chapters 2-3). Reads ``Params.gravity`` and ``Params.tilt`` (radians)."""

    def force(self, position, mass, params, boundary):
        direction = jnp.stack([jnp.sin(params.tilt), -jnp.cos(params.tilt)])
        return (mass * params.gravity)[:, None] * direction[None, :].astype(position.dtype)

    def guard_force(self, layers, largest_mass, params):
        return "weight of the column", 2.0 * layers * largest_mass * params.gravity

    def guard_speed(self, height, length, smallest_mass, params):
        if params.gravity <= 0:
            return 0.0, ""
        return (math.sqrt(2.0 * params.gravity * height),
                f"free fall under g = {params.gravity:.3g} over {height:.3g}")


@dataclass(frozen=True)
class CosineDrive(BodyForce):
    """Cosine drive of eq. 4.1, ``F = e_y F0 cos(2 pi x / L)`` (``Params.drive_amplitude``)."""

    def force(self, position, mass, params, boundary):
        fy = params.drive_amplitude * jnp.cos(2.0 * jnp.pi * position[:, 0] / boundary.width)
        return jnp.stack([jnp.zeros_like(fy), fy], axis=-1)

    def guard_force(self, layers, largest_mass, params):
        return "drive", params.drive_amplitude * max(layers, 1.0)

    def guard_speed(self, height, length, smallest_mass, params):
        if params.drive_amplitude <= 0:
            return 0.0, ""
        return (math.sqrt(params.drive_amplitude * length / smallest_mass),
                f"the drive's work over {length / 2:.3g}")


BODY_FORCES = {"gravity": TiltedGravity, "cosine_drive": CosineDrive}


def body_force(name_or_force) -> BodyForce:
    """Resolve a body force from its name (see ``BODY_FORCES``) or pass one through."""
    return _resolved(name_or_force, BODY_FORCES, BodyForce, "body force", "or pass a BodyForce")
