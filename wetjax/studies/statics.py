"""Athermal quasi-static (AQS) mechanics of piles: equilibria under load, the yield threshold as
the end of the equilibrium branch, and its implicit derivative with respect to S_c.

Thesis context: section 2.2 (force balance of a pile, eqs. 2.1-2.7) and section 2.4 (wet
bidisperse piles, Fig. 2.15). A pile is loaded infinitely slowly: at each load ``g`` (gravity at a
fixed tilt) the mobile disks sit in a minimum of the potential energy

    E(x; g) = sum_contacts U_rep(delta) + f_LB sum_bridges s - sum_mobile m g (sin t x - cos t y)

found with jax-md's FIRE and polished by Newton steps on the dense Hessian. Between minimisations
the hysteretic bridge rule of section 1.2.3 is applied (a bridge forms on contact, breaks once
s > S_c); a minimisation whose centre of mass slides downhill by more than ``runaway`` has no
equilibrium: the pile yields. g is raised in steps; the ruptures on the way are located by Newton
and applied where they happen; a step that fails without one is bisected (a fold).

Why this module exists: reverse mode through the dynamics of a creeping disordered pile is chaotic
(its tangent diverges, section notes in yielding.py), so dg_c/dS_c cannot come from it. In the
quasi-static picture, with the exact minimal bridge (constant pull f_LB for s <= S_c), S_c enters
only through the rupture condition. A wet pile yields when one bridge k reaches S_c on the
equilibrium branch x*(g) and its rupture leaves no equilibrium. The threshold condition

    phi(g_c, S_c) = s_k(x*(g_c)) - S_c = 0,       H dx*/dg = -d(grad E)/dg,

gives, by the implicit function theorem,  dg_c/dS_c = 1 / (grad s_k . dx*/dg)  (> 0: a bridge that
stretches under load breaks later when S_c is larger). Newton on phi (the same linear response)
locates g_c to the minimiser's precision with a handful of minimisations. If instead the branch
ends in a fold (the Hessian loses positivity before any rupture), S_c does not enter: the
derivative is 0 (the regular piles of Fig. 2.12).

All lengths in mean diameters, forces in f_LB, g in f_LB per unit mass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import minimize

from ..errors import InvalidInputError
from ..model import bridges as bridge_rule
from ..model.parameters import Params, max_value
from ..model.particles import Particles, validate_particles
from ..model.scene import Scene
from ..model.stability import contact_frequency

LOADS = ("gravity", "tilt", "cosine_drive")
# the Params field each load sets
LOAD_FIELDS = {"gravity": "gravity", "tilt": "tilt", "cosine_drive": "drive_amplitude"}


@dataclass(frozen=True)
class Minimiser:
    """How each equilibrium of a quasi-static search is found (the numerics, not the protocol).

    ``force_tolerance``: the largest force on a mobile disk (units of f_LB) at which a
    configuration counts as an equilibrium; ``max_iterations``: FIRE steps before a minimisation
    that is neither at rest nor sliding counts as no equilibrium; ``skin``: the surface gap
    (diameters) below which a pair enters the minimiser's pair list; ``newton_steps``: Newton
    iterations on s_k(x*(load)) = S_c that locate a rupture along the branch."""

    force_tolerance: float = 1e-9
    max_iterations: int = 200_000
    skin: float = 0.3
    newton_steps: int = 8

    def __post_init__(self):
        for name in ("force_tolerance", "skin"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise InvalidInputError(f"Minimiser.{name} must be a finite number > 0, "
                                        f"got {value!r}")
        for name in ("max_iterations", "newton_steps"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
                raise InvalidInputError(f"Minimiser.{name} must be an integer > 0, got {value!r}")


@dataclass(frozen=True)
class Equilibrium:
    """A static configuration: mobile positions, the pair list it was found with and the bridge
    mask on it. ``max_force`` is the largest residual force on a mobile disk (units f_LB)."""

    mobile_position: np.ndarray
    pairs: np.ndarray
    active: np.ndarray
    bridged: np.ndarray
    load: float
    max_force: float


@dataclass(frozen=True)
class QuasiStaticThreshold:
    """Result of :func:`quasistatic_threshold`.

    Attributes:
      value: the threshold load (g_c, or theta_c in radians for ``load="tilt"``).
      low, high: the bisection bracket (stable at ``low``, no equilibrium at ``high``).
      mechanism: "rupture" (a bridge reaching S_c ends the branch) or "fold" (the branch ends by
        loss of stability, no bridge at S_c).
      critical_pair: the disks (i, j) of the critical bridge (mechanism "rupture"), else None.
      dload_dSc: implicit derivative d(threshold)/dS_c (0 for a fold).
      minimisations: FIRE minimisations used by the bracketing and the bisection.
      newton_minimisations: minimisations of the Newton refinement on phi(g) = s_k - S_c.
      bisection_value: the bracket midpoint, before the Newton refinement.
      history: (load, stable) per bracketing/bisection probe.
      ruptures: bridges broken on the way (each at the load where it reached S_c).
    """

    value: float
    low: float
    high: float
    mechanism: str
    critical_pair: tuple[int, int] | None
    dload_dSc: float
    minimisations: int
    newton_minimisations: int
    bisection_value: float
    history: list = field(default_factory=list)
    ruptures: int = 0


# --------------------------------------------------------------------------- energy


def _check_scene(scene: Scene, load: str) -> None:
    if scene.bridges is not None and not scene.bridges.constant_pull:
        raise InvalidInputError(
            "quasi-static thresholds use the exact minimal bridge (bridges='minimal') or a dry "
            f"scene; got {scene.bridges!r}"
        )
    if load not in LOADS:
        raise InvalidInputError(f"load must be one of {LOADS}, got {load!r}")
    if scene.boundary.has_walls or scene.boundary.reflects:
        raise InvalidInputError("quasi-static piles sit on immobilized disks: remove the walls")
    if load == "cosine_drive" and not scene.boundary.periodic_y:
        raise InvalidInputError("the cosine drive (eq. 4.1) loads a periodic box: use PeriodicBox")
    law = scene.repulsion
    if law.singular_at_contact:
        raise InvalidInputError(
            f"{law!r} has infinite stiffness at contact onset, so the "
            "Hessian of an equilibrium is undefined: use a regularised onset "
            "(repulsion='nonlinear_spring_smooth' or Spring(alpha, onset=1e-6))")


def fire_time_step(scene: Scene, particles: Particles, params: Params) -> float:
    """FIRE's largest step: 0.5 / omega of the stiffest contact the pile can have (velocity
    Verlet, on which FIRE runs, is unstable beyond omega dt = 2). For a spring softer at onset
    (alpha < 1, linear start below ``onset``) that is the onset stiffness."""
    omega, _ = contact_frequency(scene, particles, params)
    law = scene.repulsion
    radius = np.asarray(particles.radius, float)[np.asarray(particles.mobile, bool)]
    r_small = float(radius.min())
    k = law.onset_stiffness(0.5 * r_small, Params(*(max_value(v) for v in params)))
    if k > 0:  # a law softer at onset: its start is its stiffest
        omega = max(omega, math.sqrt(k / (0.5 * math.pi * r_small**2)))
    return 0.5 / omega


def pair_list(position, radius, mobile, boundary, skin: float = 0.3,
              quantum: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """All pairs i < j with at least one mobile disk and a surface gap below ``skin``, padded to a
    multiple of ``quantum`` (so that rebuilds rarely recompile). Returns (pairs, active)."""
    pos = np.asarray(position, float)
    rad = np.asarray(radius, float)
    d = np.asarray(boundary.displacement(pos[:, None, :], pos[None, :, :]))
    gap = np.sqrt(np.sum(d * d, -1)) - (rad[:, None] + rad[None, :])
    mob = np.asarray(mobile, bool)
    near = (gap < skin) & (mob[:, None] | mob[None, :])
    i, j = np.nonzero(np.triu(near, 1))
    size = max(quantum, int(math.ceil(len(i) / quantum)) * quantum)
    pairs = np.zeros((size, 2), np.int32)
    pairs[: len(i), 0], pairs[: len(i), 1] = i, j
    pairs[len(i):, 1] = 1  # padding pairs (0, 1), inactive
    active = np.zeros(size, bool)
    active[: len(i)] = True
    return pairs, active


def _carry_mask(old_pairs, old_active, old_bridged, new_pairs):
    """Bridges of the old pair list on the new one (matching disk pairs)."""
    keep = old_active & old_bridged
    key = set(map(tuple, old_pairs[keep].tolist()))
    return np.array([tuple(p) in key for p in new_pairs.tolist()], bool)


def _convex_newton_step(energy, n: int):
    """The Newton step function x -> (x - step, convex) on ``energy`` (traced; n unknowns): a
    Cholesky solve of the Hessian, so it only exists where E is convex, its longest component
    clipped to 0.02 diameters (step 0 where the Hessian is not positive definite)."""
    hess = jax.hessian(energy)

    def newton_step(x):
        g = jax.grad(energy)(x).reshape(n)
        h = hess(x).reshape(n, n)
        chol = jnp.linalg.cholesky(h)
        step = jax.scipy.linalg.cho_solve((chol, True), g).reshape(x.shape)
        size = jnp.max(jnp.abs(step))
        convex = jnp.all(jnp.isfinite(step))
        step = jnp.where(convex, step * jnp.minimum(1.0, 0.02 / size), 0.0)
        return x - step, convex

    return newton_step


def _energy_newton(energy, newton_step, x0, force_tolerance):
    """Up to 60 convex Newton steps from x0 that never raise ``energy`` (traced): returns
    (x, ok), ok where they reached a largest force below ``force_tolerance`` (f_LB)."""

    def newton_cond(carry):
        x, k, ok, f = carry
        return ok & (k < 60) & (f >= force_tolerance)

    def newton_body(carry):
        x, k, ok, f = carry
        x_new, convex = newton_step(x)
        ok = ok & convex & (energy(x_new) <= energy(x) + 1e-12 * jnp.abs(energy(x)))
        x = jnp.where(ok, x_new, x)
        return x, k + 1, ok, jnp.max(jnp.abs(jax.grad(energy)(x)))

    f0 = jnp.max(jnp.abs(jax.grad(energy)(x0)))
    x_newton, _, ok, f = jax.lax.while_loop(newton_cond, newton_body, (x0, 0, True, f0))
    return x_newton, ok & (f < force_tolerance)


class _Model:
    """Compiled energy, forces, Hessian and minimiser of one pile (static shapes)."""

    # retry a failed minimisation from the unpredicted start (see _Search.equilibrate)
    retry_unpredicted = False

    def __init__(self, scene: Scene, particles: Particles, load: str):
        self.scene = scene
        self.law = scene.repulsion
        self.wet = scene.bridges is not None
        self.boundary = scene.boundary
        self.load = load
        self.radius = jnp.asarray(particles.radius, jnp.float64)
        self.mobile = np.asarray(particles.mobile, bool)
        self.mobile_index = jnp.asarray(np.flatnonzero(self.mobile))
        self.all_position = jnp.asarray(particles.position, jnp.float64)
        self.mass = jnp.pi * self.radius[self.mobile_index] ** 2

    def positions(self, x):
        return self.all_position.at[self.mobile_index].set(x)

    def centre_x(self, x) -> float:
        """Mass-weighted mean x of the mobile disks (host side; the runaway is measured on it)."""
        mass = np.asarray(self.mass)
        return float(np.sum(mass * np.asarray(x)[:, 0]) / np.sum(mass))

    def separations(self, x, pairs):
        pos = self.positions(x)
        pi, pj = pos[pairs[:, 0]], pos[pairs[:, 1]]
        dx, dy = self.boundary.displacement_xy(pi[:, 0] - pj[:, 0], pi[:, 1] - pj[:, 1])
        r = jnp.sqrt(dx * dx + dy * dy)
        return r - (self.radius[pairs[:, 0]] + self.radius[pairs[:, 1]])

    def internal_energy(self, x, pairs, active, bridged, params):
        """Contact and bridge energy (units f_LB x diameter)."""
        ri, rj = self.radius[pairs[:, 0]], self.radius[pairs[:, 1]]
        contact = ri + rj
        s = self.separations(x, pairs)
        _, e_rep = self.law.pair(s + contact, contact, ri * rj / contact, params)
        e = jnp.sum(jnp.where(active, e_rep, 0.0))
        if self.wet:
            # the bridged branch: constant pull f_LB, energy f_LB s (rupture is applied between
            # minimisations, so the branch stays smooth for Newton and the linear response)
            e = e + params.capillary_force * jnp.sum(jnp.where(active & bridged, s, 0.0))
        return e

    def energy(self, x, pairs, active, bridged, load_value, params):
        """E(x; load) of the module docstring (units f_LB x diameter)."""
        e = self.internal_energy(x, pairs, active, bridged, params)
        g, tilt = (load_value, params.tilt) if self.load == "gravity" else (
            params.gravity, load_value)
        down = jnp.sin(tilt) * x[:, 0] - jnp.cos(tilt) * x[:, 1]
        return e - jnp.sum(self.mass * g * down)

    @partial(jax.jit, static_argnums=(0, 10))
    def relax(self, x0, pairs, active, bridged, load_value, params, force_tolerance,
              max_iterations, runaway, dt_max):
        """Minimise E from x0 with the bridge mask fixed (:meth:`_DriveModel.relax` overrides
        this for the cosine drive, which has no energy).

        First Newton's method on the dense Hessian (positive modes only), accepted if it
        converges in a few steps without meeting a negative curvature or a long step -- the usual
        case from a predicted start near the equilibrium. Otherwise FIRE (``dt_max``: its largest
        step) until the largest force < force_tolerance, the downhill centre-of-mass displacement
        exceeds ``runaway`` (no equilibrium), or ``max_iterations``, then a Newton polish.
        Returns (x, max_force, FIRE iterations, slid).
        """
        energy = lambda x: self.energy(x, pairs, active, bridged, load_value, params)  # noqa: E731
        newton_step = _convex_newton_step(energy, x0.size)
        tilt = params.tilt if self.load == "gravity" else load_value
        downhill = self._downhill(x0, tilt)
        x_newton, ok = _energy_newton(energy, newton_step, x0, force_tolerance)

        def fire(x0):
            return self._energy_fire(energy, newton_step, downhill, x0, force_tolerance,
                                     max_iterations, runaway, dt_max)

        x, k, slid = jax.lax.cond(ok, lambda x0: (x_newton, 0, False), fire, x0)
        force = -jax.grad(energy)(x)
        return x, jnp.max(jnp.abs(force)), k, slid

    def _downhill(self, x0, tilt):
        """The function x -> downhill displacement of the mobile centre of mass from x0's (traced;
        diameters, positive down the slope of ``tilt``)."""
        com0 = jnp.sum(self.mass * x0[:, 0]) / jnp.sum(self.mass)

        def downhill(x):
            return (jnp.sum(self.mass * x[:, 0]) / jnp.sum(self.mass) - com0) * jnp.sign(
                jnp.sin(tilt) + 1e-300)

        return downhill

    def _energy_fire(self, energy, newton_step, downhill, x0, force_tolerance, max_iterations,
                     runaway, dt_max):
        """FIRE on ``energy`` from x0, then 3 Newton polish steps (none once it slid): returns
        (x, FIRE iterations, slid) with slid = downhill(x) >= ``runaway`` diameters."""
        init, apply = minimize.fire_descent(energy, lambda r, dr: r + dr,
                                            dt_start=dt_max / 10, dt_max=dt_max)

        def cond(carry):
            state, k = carry
            f = jnp.max(jnp.abs(state.force))
            return (f > force_tolerance) & (k < max_iterations) & (
                downhill(state.position) < runaway)

        def body(carry):
            state, k = carry
            return apply(state), k + 1

        state, k = jax.lax.while_loop(cond, body,
                                      (init(x0, mass=self.mass[:, None]), 0))
        slid = downhill(state.position) >= runaway

        def polish(x, _):
            x_new, convex = newton_step(x)
            return jnp.where(slid | ~convex, x, x_new), None

        x, _ = jax.lax.scan(polish, state.position, None, length=3)
        return x, k, slid

    @partial(jax.jit, static_argnums=0)
    def response(self, x, pairs, active, bridged, load_value, params):
        """dx*/d(load) of the equilibrium x (pseudo-inverse of the Hessian on its positive
        modes) and the separations with their gradients: (dx, s, ds/d(load))."""
        energy = lambda x, lv: self.energy(x, pairs, active, bridged, lv, params)  # noqa: E731
        n = x.size
        h = jax.hessian(energy)(x, load_value).reshape(n, n)
        b = jax.jacfwd(jax.grad(energy), argnums=1)(x, load_value).reshape(n)
        w, v = jnp.linalg.eigh(h)
        inv = jnp.where(w > 1e-9 * jnp.max(jnp.abs(w)), 1.0 / w, 0.0)
        dx = -(v @ (inv * (v.T @ b))).reshape(x.shape)
        s, ds = jax.jvp(lambda y: self.separations(y, pairs), (x,), (dx,))
        return dx, s, ds


def _residual_newton(res, newton_step, x0, force_tolerance):
    """Up to 40 Newton steps on the residual ``res`` from x0, stopped where the largest
    residual rises tenfold (traced): returns (x, ok), ok where they reached a largest residual
    below ``force_tolerance`` (f_LB)."""

    def fmax(x):
        return jnp.max(jnp.abs(res(x)))

    def newton_cond(carry):
        x, k, ok, f = carry
        return ok & (k < 40) & (f >= force_tolerance)

    def newton_body(carry):
        x, k, ok, f = carry
        x_new, finite = newton_step(x)
        f_new = fmax(x_new)
        # clipped steps may raise the residual a little far from the solution; a rise
        # by 10x means Newton is not converging here
        ok = ok & finite & (f_new < 10 * f)
        return jnp.where(ok, x_new, x), k + 1, ok, jnp.where(ok, f_new, f)

    x_newton, _, ok, f = jax.lax.while_loop(newton_cond, newton_body,
                                            (x0, 0, True, fmax(x0)))
    return x_newton, ok & (f < force_tolerance)


class _DriveModel(_Model):
    """The solid box under the cosine drive of eq. 4.1 (chapter 4), quasi-statically.

    The drive has a curl (d F_y / dx != 0), so there is no energy to minimise: equilibria are
    zeros of the force residual. A finite sample feels a net drive force (the sum of
    cos(2 pi x_i / L) over its disks is not 0), under which a solid accelerates as a rigid body
    (Fig. 4.3): equilibria are taken in the frame that accelerates with the centre of mass,

        R_i(x; F0) = -dE_int/dx_i + F0 cos(2 pi x_i / L) e_y - m_i a,   a = sum_j F_j / M,

    E_int the contact and bridge energy of :class:`_Model`. The residual sums to 0 identically
    (2 dependent equations), so the centre of mass is held fixed (two constraint rows in every
    Newton and linear-response solve). Stability is static: the symmetric part of the
    mass-scaled Jacobian is negative definite off the centre-of-mass directions (see
    :meth:`stable`). The progress measure of a run-away (``centre_x``) is the drive's
    conjugate displacement sum_i m_i cos(2 pi x_i / L) (y_i - y_com) / M, which grows without
    bound once the solid flows."""

    # measured on an 8 x 8 solid: a 10 % load step predicted linearly failed where the
    # equilibrium itself, as a start, found the next equilibrium
    retry_unpredicted = True

    def __init__(self, scene: Scene, particles: Particles, load: str):
        super().__init__(scene, particles, load)
        self.width = float(scene.boundary.width)

    def residual(self, x, pairs, active, bridged, load_value, params):
        f = -jax.grad(self.internal_energy)(x, pairs, active, bridged, params)
        fy = load_value * jnp.cos(2.0 * jnp.pi * x[:, 0] / self.width)
        ext = jnp.stack([jnp.zeros_like(fy), fy], -1)
        acc = jnp.sum(ext, 0) / jnp.sum(self.mass)
        return f + ext - self.mass[:, None] * acc[None, :]

    def _progress(self, x):
        m = self.mass
        y = x[:, 1] - jnp.sum(m * x[:, 1]) / jnp.sum(m)
        return jnp.sum(m * jnp.cos(2.0 * jnp.pi * x[:, 0] / self.width) * y) / jnp.sum(m)

    def centre_x(self, x) -> float:
        return float(self._progress(jnp.asarray(x)))

    def _constraints(self, n):
        m = jnp.repeat(self.mass, 2).reshape(-1, 2)
        return jnp.stack([(m * jnp.array([1.0, 0.0])).reshape(n),
                          (m * jnp.array([0.0, 1.0])).reshape(n)]) / jnp.sum(self.mass)

    def _solve(self, jac, rhs):
        """The centre-of-mass-fixed solution of jac dx = rhs: LU of the Jacobian bordered by the
        two centre-of-mass rows, [[J, C^T], [C, 0]] [dx, lam] = [rhs, 0] (nonsingular: J's left
        null vectors are the two sums, its right null space the y translation and the x-phase
        mode, which C fixes; lam = 0 where rhs sums to 0, as residuals do). ~5x faster than
        least squares on the stacked rows at 560 unknowns."""
        n = rhs.size
        c = self._constraints(n)
        a = jnp.block([[jac, c.T], [c, jnp.zeros((2, 2))]])
        return jnp.linalg.solve(a, jnp.concatenate([rhs, jnp.zeros(2)]))[:n]

    def stable(self, x, pairs, active, bridged, load_value, params):
        """Static stability: the symmetric part of the mass-scaled Jacobian, with the two
        centre-of-mass directions penalised away, is negative definite (a Cholesky of its
        negative succeeds). The antisymmetric part the curl of the drive adds is ~F0 2 pi / L,
        1e-7 of the contact stiffness, so it moves the spectrum only at a fold's last digits.
        Returns -1 (stable) or +1."""
        n = x.size
        jac = jax.jacfwd(self.residual)(x, pairs, active, bridged, load_value,
                                        params).reshape(n, n)
        w = 1.0 / jnp.sqrt(jnp.repeat(self.mass, 2))
        sym = -0.5 * (jac + jac.T) * w[:, None] * w[None, :]
        c = self._constraints(n) * w[None, :]  # the translations in mass-scaled coordinates
        c = c / jnp.linalg.norm(c, axis=1, keepdims=True)
        scale = jnp.max(jnp.abs(jnp.diag(sym)))
        chol = jnp.linalg.cholesky(sym + scale * (c.T @ c))
        return jnp.where(jnp.all(jnp.isfinite(chol)), -1.0, 1.0)

    @partial(jax.jit, static_argnums=(0, 10))
    def relax(self, x0, pairs, active, bridged, load_value, params, force_tolerance,
              max_iterations, runaway, dt_max):
        """An equilibrium near x0 with the bridge mask fixed (overrides :meth:`_Model.relax`:
        the drive has no energy to minimise): Newton on the residual (accepted
        if it converges in a few clipped steps to a stable equilibrium), else FIRE on the
        residual until the largest force < force_tolerance, the conjugate displacement grows
        by ``runaway`` (the solid flows: no equilibrium) or ``max_iterations``, then a Newton
        polish. Returns (x, max_force, FIRE iterations, slid)."""
        res = lambda x: self.residual(x, pairs, active, bridged, load_value, params)  # noqa: E731
        p0 = self._progress(x0)
        newton_step = self._residual_newton_step(res, x0.size)
        x_newton, ok = _residual_newton(res, newton_step, x0, force_tolerance)
        ok = ok & (self.stable(x_newton, pairs, active, bridged, load_value, params) < 0)

        def fire(x0):
            return self._residual_fire(res, newton_step, p0, x0, force_tolerance,
                                       max_iterations, runaway, dt_max)

        x, k, slid = jax.lax.cond(ok, lambda x0: (x_newton, 0, False), fire, x0)
        return x, jnp.max(jnp.abs(res(x))), k, slid

    def _residual_newton_step(self, res, n: int):
        """The Newton step function x -> (x + step, finite) on the residual ``res`` (traced; n
        unknowns), centre of mass fixed, its longest component clipped to 0.02 diameters (x
        unchanged where the solve is not finite)."""

        def newton_step(x):
            r = res(x).reshape(n)
            jac = jax.jacfwd(res)(x).reshape(n, n)
            step = self._solve(jac, -r).reshape(x.shape)
            size = jnp.max(jnp.abs(step))
            finite = jnp.all(jnp.isfinite(step))
            return jnp.where(finite, x + step * jnp.minimum(1.0, 0.02 / size), x), finite

        return newton_step

    def _residual_fire(self, res, newton_step, p0, x0, force_tolerance, max_iterations, runaway,
                       dt_max):
        """FIRE on the residual ``res`` from x0, then up to 3 Newton polish steps that lower the
        largest residual (none once it flowed): returns (x, FIRE iterations, slid) with slid =
        the conjugate displacement grew from ``p0`` by ``runaway`` or more."""
        init, apply = minimize.fire_descent(res, lambda r, dr: r + dr,
                                            dt_start=dt_max / 10, dt_max=dt_max)

        def cond(carry):
            state, k = carry
            return (jnp.max(jnp.abs(state.force)) > force_tolerance) & (
                k < max_iterations) & (self._progress(state.position) - p0 < runaway)

        def body(carry):
            state, k = carry
            return apply(state), k + 1

        state, k = jax.lax.while_loop(cond, body, (init(x0, mass=self.mass[:, None]), 0))
        slid = self._progress(state.position) - p0 >= runaway

        def fmax(x):
            return jnp.max(jnp.abs(res(x)))

        def polish(x, _):
            x_new, finite = newton_step(x)
            better = finite & (fmax(x_new) < fmax(x)) & ~slid
            return jnp.where(better, x_new, x), None

        x, _ = jax.lax.scan(polish, state.position, None, length=3)
        return x, k, slid

    @partial(jax.jit, static_argnums=0)
    def response(self, x, pairs, active, bridged, load_value, params):
        """dx*/dF0 of the equilibrium x (centre of mass fixed) and the separations with their
        derivatives: (dx, s, ds/dF0)."""
        n = x.size
        jac = jax.jacfwd(self.residual)(x, pairs, active, bridged, load_value,
                                        params).reshape(n, n)
        b = jax.jacfwd(self.residual, argnums=4)(x, pairs, active, bridged, load_value,
                                                  params).reshape(n)
        dx = self._solve(jac, -b).reshape(x.shape)
        s, ds = jax.jvp(lambda y: self.separations(y, pairs), (x,), (dx,))
        return dx, s, ds


_MODELS: dict = {}


def _model(scene: Scene, particles: Particles, load: str) -> _Model:
    """One compiled model per pile, so that thresholds at many S_c share the compilation."""
    key = (scene, load, np.asarray(particles.position, float).tobytes(),
           np.asarray(particles.radius, float).tobytes(),
           np.asarray(particles.mobile, bool).tobytes())
    if key not in _MODELS:
        if len(_MODELS) >= 8:
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[key] = (_DriveModel if load == "cosine_drive" else _Model)(scene, particles,
                                                                             load)
    return _MODELS[key]


# --------------------------------------------------------------------------- equilibria


@dataclass
class _Search:
    model: _Model
    params: Params
    force_tolerance: float
    max_iterations: int
    runaway: float
    skin: float
    dt_max: float
    minimisations: int = 0

    def minimise(self, x, pairs, active, bridged, load_value, reference):
        """One minimisation from x with a fixed mask. ``reference``: the downhill centre of mass
        the runaway is measured from. Returns (x, max_force, slid)."""
        self.minimisations += 1
        # the runaway counts from the reference configuration, not from this start
        done = self.model.centre_x(x) - reference
        x, fmax, k, slid = self.model.relax(
            jnp.asarray(x), jnp.asarray(pairs), jnp.asarray(active), jnp.asarray(bridged),
            float(load_value), self.params, self.force_tolerance, self.max_iterations,
            self.runaway - done, self.dt_max)
        fmax = float(fmax)
        if not bool(slid) and fmax > self.force_tolerance * 10 and int(k) >= self.max_iterations:
            # neither at rest nor sliding within the budget: count as no equilibrium
            slid = True
        return np.asarray(x), fmax, bool(slid)

    def equilibrate(self, eq: Equilibrium, load_value, reference, rule: bool = True,
                    max_rounds: int = 200):
        """Minimise at ``load_value`` from eq, applying the bridge rule between minimisations
        until it changes nothing. Returns the new Equilibrium, or None if the pile slides."""
        x, pairs, active, bridged = eq.mobile_position, eq.pairs, eq.active, eq.bridged
        sc = float(self.params.rupture_separation)
        predicted = eq.max_force <= 10 * self.force_tolerance
        if predicted:
            # start from the linear prediction along the branch: Newton then usually suffices
            dx, _, _ = self.model.response(jnp.asarray(x), jnp.asarray(pairs), jnp.asarray(active),
                                           jnp.asarray(bridged), eq.load, self.params)
            x = np.asarray(x) + np.asarray(dx) * (float(load_value) - eq.load)
        for _ in range(max_rounds):
            x, fmax, slid = self.minimise(x, pairs, active, bridged, load_value, reference)
            if slid and predicted and self.model.retry_unpredicted:
                # near a rearrangement the linear prediction can overshoot into a neighbouring
                # basin that flows: try once more from the equilibrium itself
                predicted = False
                x, fmax, slid = self.minimise(eq.mobile_position, pairs, active, bridged,
                                              load_value, reference)
            predicted = False
            if slid:
                return None
            pos = np.asarray(self.model.positions(jnp.asarray(x)))
            new_pairs, new_active = pair_list(pos, self.model.radius, self.model.mobile,
                                              self.model.boundary, self.skin)
            if new_pairs.shape != pairs.shape or np.any(new_pairs != pairs):
                bridged = _carry_mask(pairs, active, bridged, new_pairs)
                pairs, active = new_pairs, new_active
            if not (self.model.wet and rule):
                break
            s = np.asarray(self.model.separations(jnp.asarray(x), jnp.asarray(pairs)))
            updated = bridge_rule.update_mask(bridged, s, active, sc)
            if np.array_equal(updated, bridged):
                break
            bridged = updated
        else:
            raise InvalidInputError("the bridge rule did not settle in 200 rounds")
        return Equilibrium(x, pairs, active, bridged, float(load_value), fmax)


def _initial_equilibrium(model: _Model, particles: Particles, search: _Search, load_value,
                         bridged_pairs=None):
    """The pile as given, bridged on its contacts (as a dynamic run starts) and on
    ``bridged_pairs`` ((k, 2) disk indices, e.g. the bridges of an evolved state, stretched
    ones included), relaxed at ``load_value``; None if it has no equilibrium there."""
    x = np.asarray(particles.position, float)[model.mobile]
    pairs, active = pair_list(particles.position, particles.radius, particles.mobile,
                              model.boundary, search.skin)
    s = np.asarray(model.separations(jnp.asarray(x), jnp.asarray(pairs)))
    given = np.zeros_like(active)
    if bridged_pairs is not None and len(bridged_pairs):
        bp = np.sort(np.asarray(bridged_pairs, int).reshape(-1, 2), axis=1)
        given = _carry_mask(bp, np.ones(len(bp), bool), np.ones(len(bp), bool), pairs) & active
        if given.sum() < len(np.unique(bp, axis=0)):
            raise InvalidInputError("some bridged pairs are beyond the pair list's skin")
    bridged = bridge_rule.update_mask(given, s, active,
                                      float(search.params.rupture_separation)) & model.wet
    start = Equilibrium(x, pairs, active, bridged, float(load_value), math.inf)
    reference = model.centre_x(x)
    return search.equilibrate(start, load_value, reference), reference


# --------------------------------------------------------------------------- thresholds


def quasistatic_threshold(
    scene: Scene,
    particles: Particles,
    params: Params,
    *,
    load: str = "gravity",
    start: float,
    growth: float = 1.1,
    maximum: float | None = None,
    tolerance: float = 1e-4,
    runaway: float = 0.5,
    minimiser: Minimiser = Minimiser(),
    locate_ruptures: bool = True,
    bridged_pairs=None,
) -> QuasiStaticThreshold:
    """The quasi-static yield threshold of a pile and its implicit S_c-derivative.

    The load (``"gravity"`` at ``params.tilt``, ``"tilt"`` in radians at ``params.gravity``, or
    ``"cosine_drive"``: F0 of eq. 4.1 on a periodic box, see :class:`_DriveModel`) starts at
    ``start`` and is multiplied by ``growth`` while the pile finds an equilibrium (bridge rule
    applied). Before each step the first bridge to reach S_c on the current branch is located by
    Newton on s_k(x*(g)) = S_c and broken exactly there, so the path does not depend on the
    steps. If the pile then slides, that load is g_c (mechanism "rupture", dg_c/dS_c =
    1/(ds_k/dg)). If a step fails with no rupture predicted, it is bisected to relative
    ``tolerance`` and the end of the branch inside the bracket is classified: a bridge reaching
    S_c there (Newton-refined and confirmed by probes just below and above) or a fold
    (derivative 0). ``runaway``: downhill centre-of-mass displacement (diameters) that counts as
    sliding. ``minimiser``: how each equilibrium is found (:class:`Minimiser`: force tolerance,
    iteration budget, pair-list skin, Newton steps). ``locate_ruptures=False`` turns the rupture
    prediction off (ruptures then happen at the load steps, and the threshold comes from
    bisection alone: the reference that counts what the Newton location saves).
    ``bridged_pairs`` ((k, 2) disk indices) are bridged at the start besides the contacts (an
    evolved solid's bridges, stretched ones included). Raises InvalidInputError for bad input,
    before anything compiles.
    """
    _check_threshold_input(scene, particles, load, start, growth, tolerance, runaway,
                           minimiser)
    if maximum is None:
        maximum = start * growth**60
    params = params.replace(**{LOAD_FIELDS[load]: float(start)}).astype(jnp.float64)
    model = _model(scene, particles, load)
    newton_steps = minimiser.newton_steps
    search = _Search(model, params, minimiser.force_tolerance, minimiser.max_iterations, runaway,
                     minimiser.skin, fire_time_step(scene, particles, params))
    history = []
    eq, reference = _initial_equilibrium(model, particles, search, start, bridged_pairs)
    history.append((float(start), eq is not None))
    if eq is None:
        raise InvalidInputError(f"the pile has no equilibrium at the starting load {start:g}")
    path = _Path(search, reference, history)
    eq, low, high, ruptures, ended = _raise_load(path, eq, start, growth, maximum, newton_steps,
                                                 locate_ruptures)
    if ended is not None:
        return ended
    # no rupture was predicted before the load step that failed: the branch ends in a fold (or a
    # rupture the linear prediction missed) inside (low, high)
    return _end_of_branch(path, eq, low, high, tolerance, newton_steps, ruptures)


def _check_threshold_input(scene: Scene, particles: Particles, load: str, start, growth,
                           tolerance, runaway, minimiser) -> None:
    """Nothing; raises InvalidInputError for an input :func:`quasistatic_threshold` refuses."""
    _check_scene(scene, load)
    validate_particles(particles, scene.boundary)
    if not isinstance(minimiser, Minimiser):
        raise InvalidInputError(f"minimiser must be a statics.Minimiser, got {minimiser!r}")
    for name, value in (("start", start), ("growth", growth), ("tolerance", tolerance),
                        ("runaway", runaway)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise InvalidInputError(f"{name} must be a finite number > 0, got {value!r}")
    if growth <= 1.0:
        raise InvalidInputError("growth must be > 1")


@dataclass
class _Path:
    """The quasi-static path of one threshold search: its minimiser, the centre of mass the
    runaway counts from and the (load, stable) history of its probes."""

    search: _Search
    reference: float
    history: list

    def probe(self, eq: Equilibrium, load):
        """Equilibrium at ``load`` from eq (None: the pile slides), recorded in history."""
        new = self.search.equilibrate(eq, load, self.reference)
        self.history.append((load, new is not None))
        return new


def _raise_load(path: _Path, eq: Equilibrium, start, growth, maximum, newton_steps: int,
                locate_ruptures: bool):
    """Loads multiplied by ``growth`` from ``start`` until one fails, each located rupture
    broken where it happens. Returns (eq, low, high, ruptures, ended): ``ended`` is the
    QuasiStaticThreshold where a rupture ended the branch, else None and the pile holds at
    ``low`` (eq) and slides at ``high``."""
    search, reference = path.search, path.reference
    low, high = start, None
    ruptures = 0
    while high is None:
        target = low * growth
        if target > maximum:
            raise InvalidInputError(f"the pile still holds at the maximum load {maximum:g}")
        event = (_next_rupture(search, eq, target, reference, newton_steps)
                 if locate_ruptures else None)
        if event is not None:
            # process the rupture exactly where it happens: the quasi-static path does not
            # depend on the load steps
            branch, k, slope = event
            after = _rupture(branch, k)
            past = branch.load * (1 + EVENT_MARGIN)
            new = path.probe(after, past)
            ruptures += 1
            if new is None:
                pair = (int(branch.pairs[k, 0]), int(branch.pairs[k, 1]))
                return eq, low, past, ruptures, QuasiStaticThreshold(
                    value=branch.load, low=branch.load, high=past, mechanism="rupture",
                    critical_pair=pair, dload_dSc=1.0 / slope,
                    minimisations=search.minimisations, newton_minimisations=0,
                    bisection_value=branch.load, history=path.history, ruptures=ruptures)
            eq, low = new, past
            continue
        new = path.probe(eq, target)
        if new is None:
            high = target
        else:
            eq, low = new, target
    return eq, low, high, ruptures, None


def _bisect(path: _Path, eq: Equilibrium, low, high, tolerance):
    """The bracket (low, high) bisected to relative ``tolerance``: returns (equilibrium at the
    new low, low, high)."""
    while (high - low) > tolerance * low:
        mid = 0.5 * (low + high)
        new = path.probe(eq, mid)
        if new is None:
            high = mid
        else:
            eq, low = new, mid
    return eq, low, high


def _end_of_branch(path: _Path, eq: Equilibrium, low, high, tolerance, newton_steps: int,
                   ruptures: int) -> QuasiStaticThreshold:
    """The threshold inside the failed step (low, high): bisected, then classified as a
    confirmed rupture (Newton-refined), a fold, or "unconfirmed" after 4 tightenings."""
    search, reference = path.search, path.reference
    eq, low, high = _bisect(path, eq, low, high, tolerance)
    bisection_minimisations = search.minimisations
    for _ in range(4):
        event = _next_rupture(search, eq, high + (high - low), reference, newton_steps,
                              floor=low - (high - low))
        if event is None:
            value, mechanism, pair, derivative = 0.5 * (low + high), "fold", None, 0.0
            break
        branch, k, slope = event
        value, mechanism, derivative = branch.load, "rupture", 1.0 / slope
        pair = (int(branch.pairs[k, 0]), int(branch.pairs[k, 1]))
        if _confirmed(search, eq, value, reference):
            break
        # the first rupture on the branch was not the one that fails the pile: tighten
        tolerance = max(tolerance / 100, 1e-12)
        eq, low, high = _bisect(path, eq, low, high, tolerance)
    else:
        value, mechanism, pair, derivative = 0.5 * (low + high), "unconfirmed", None, math.nan
    return QuasiStaticThreshold(
        value=value, low=low, high=high, mechanism=mechanism, critical_pair=pair,
        dload_dSc=derivative, minimisations=bisection_minimisations,
        newton_minimisations=search.minimisations - bisection_minimisations,
        bisection_value=0.5 * (low + high), history=path.history, ruptures=ruptures)


# a rupture at load g* is applied at g* (1 + EVENT_MARGIN)
EVENT_MARGIN = 1e-9


def _confirmed(search: _Search, eq: Equilibrium, value: float, reference: float,
               margin: float = 1e-7) -> bool:
    """Does the pile hold just below ``value`` and slide just above it?"""
    below = search.equilibrate(eq, value * (1 - margin), reference)
    return below is not None and search.equilibrate(below, value * (1 + margin),
                                                    reference) is None


def _rupture(eq: Equilibrium, k: int) -> Equilibrium:
    """``eq`` with bridge k broken (no longer an equilibrium: max_force unknown)."""
    bridged = eq.bridged.copy()
    bridged[k] = False
    return Equilibrium(eq.mobile_position, eq.pairs, eq.active, bridged, eq.load, math.inf)


def _next_rupture(search: _Search, eq: Equilibrium, limit: float, reference: float,
                  newton_steps: int, floor: float | None = None):
    """The first bridge to reach S_c on the branch of ``eq`` (bridge set frozen) at a load
    below ``limit``: Newton on phi(g) = s_k(x*(g)) - S_c with phi' = ds_k/dg from the linear
    response. Returns (equilibrium at g*, k, ds_k/dg at g*) or None (no such rupture; or the
    frozen branch ends first)."""
    model, params = search.model, search.params
    if not model.wet:
        return None
    sc = float(params.rupture_separation)
    args = tuple(jnp.asarray(a) for a in (eq.pairs, eq.active, eq.bridged))
    x, g = np.asarray(eq.mobile_position), eq.load
    dx, s, ds = (np.asarray(a) for a in model.response(jnp.asarray(x), *args, g, params))
    live = eq.active & eq.bridged & (ds > 0)
    if not np.any(live):
        return None
    reach = np.where(live, g + (sc - s) / np.where(live, ds, 1.0), np.inf)
    k = int(np.argmin(reach))
    span = limit - g
    if reach[k] > limit + 0.5 * span:  # margin: the branch is not linear
        return None
    lowest = g if floor is None else floor
    fmax = eq.max_force
    for _ in range(newton_steps):
        g_new = float(np.clip(g - (s[k] - sc) / ds[k], lowest, limit + span))
        guess = x + dx * (g_new - g)
        x_new, fmax, slid = search.minimise(guess, eq.pairs, eq.active, eq.bridged, g_new,
                                            reference)
        if slid:  # the frozen branch ended (fold) before the bridge reached S_c
            return None
        x, g = x_new, g_new
        dx, s, ds = (np.asarray(a) for a in model.response(jnp.asarray(x), *args, g, params))
        if abs(s[k] - sc) < 1e-10 * max(1.0, sc) or ds[k] <= 0:
            break
    if abs(s[k] - sc) > 1e-8 or ds[k] <= 0 or g > limit:
        return None
    return Equilibrium(x, eq.pairs, eq.active, eq.bridged, float(g), fmax), k, float(ds[k])
