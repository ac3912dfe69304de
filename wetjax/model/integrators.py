"""Integrators: the 5th-order Gear predictor-corrector for second-order ODEs (section 1.3.1,
eqs. 1.6-1.17, tables 1.3-1.4) and velocity Verlet for comparison.

The state carries the time derivatives ``D[k] = d^k r / dt^k`` unscaled (r, v, a, b, c for Gear;
r, v, a for Verlet), so the time step may change between protocol stages without rescaling.
One force evaluation per step; velocity-dependent forces are evaluated on the predicted velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp

from ..errors import InvalidInputError

GEAR5_COEFFICIENTS = (19.0 / 120.0, 3.0 / 4.0, 1.0, 1.0 / 2.0, 1.0 / 12.0)  # table 1.4
GEAR_ORDER = 5  # number of carried derivatives r, v, a, b, c
VERLET_ORDER = 3


def taylor_coefficient(i: int, dt):
    """``C(i) = dt**i / i!`` (eq. 1.6)."""
    return dt**i / math.factorial(i)


def gear_predict_position(derivatives: jax.Array, dt) -> jax.Array:
    """The predicted position alone (eq. 1.6), the same expression as in :func:`gear_predict`."""
    r, v, a, b, c = derivatives
    c1, c2, c3, c4 = (taylor_coefficient(i, dt) for i in (1, 2, 3, 4))
    return r + v * c1 + a * c2 + b * c3 + c * c4


def _like(derivatives, parts):
    """The parts as the caller's layout: a tuple stays a tuple (the loops' split layout, see
    :mod:`wetjax.sim.layouts`), a stack stays a stack."""
    if isinstance(derivatives, tuple):
        return tuple(parts)
    return jnp.stack(parts)


def gear_predict(derivatives: jax.Array, dt) -> jax.Array:
    """Taylor predictor of eqs. 1.6-1.10 on the stack ``(5, N, 2)`` of r, v, a, b, c (or the
    tuple of the five)."""
    r, v, a, b, c = derivatives
    c1, c2, c3, c4 = (taylor_coefficient(i, dt) for i in (1, 2, 3, 4))
    return _like(
        derivatives,
        [
            gear_predict_position(derivatives, dt),
            v + a * c1 + b * c2 + c * c3,
            a + b * c1 + c * c2,
            b + c * c1,
            c,
        ]
    )


def gear_correct(predicted: jax.Array, acceleration: jax.Array, dt) -> jax.Array:
    """Corrector of eqs. 1.12-1.17 with the coefficients of table 1.3:
    ``Delta = f/m - a_pred``; r += G0 C(2) Delta, v += G1 C(2)/C(1) Delta, a = f/m,
    b += G3 C(2)/C(3) Delta, c += G4 C(2)/C(4) Delta."""
    g0, g1, _, g3, g4 = GEAR5_COEFFICIENTS
    r, v, a, b, c = predicted
    delta = acceleration - a
    c2 = taylor_coefficient(2, dt)
    return _like(
        predicted,
        [
            r + g0 * c2 * delta,
            v + g1 * c2 / taylor_coefficient(1, dt) * delta,
            acceleration,
            b + g3 * c2 / taylor_coefficient(3, dt) * delta,
            c + g4 * c2 / taylor_coefficient(4, dt) * delta,
        ]
    )


def gear_initial_derivatives(acceleration_fn, position, velocity) -> jax.Array:
    """r, v, a, b, c at t = 0 from the dynamics: a = f/m, b = da/dt and c = d2a/dt2 by nested
    forward-mode derivatives along the trajectory (starting b and c at zero makes Gear-5 drop to
    global order ~2). ``acceleration_fn(r, v)`` must be smooth at the initial point; non-finite
    values (a contact exactly at onset of an alpha < 1 law) are replaced by zero."""
    a = acceleration_fn(position, velocity)

    def jerk_fn(r, v, acc):
        return jax.jvp(acceleration_fn, (r, v), (v, acc))[1]

    b = jerk_fn(position, velocity, a)
    c = jax.jvp(jerk_fn, (position, velocity, a), (velocity, a, b))[1]
    clean = lambda x: jnp.where(jnp.isfinite(x), x, 0.0)  # noqa: E731
    return jnp.stack([position, velocity, a, clean(b), clean(c)])


def verlet_drift(derivatives: jax.Array, dt) -> jax.Array:
    """First half of velocity Verlet on (r, v, a): half kick then drift.
    Returns (r(t+dt), v(t+dt/2), a(t)); forces are then evaluated at r(t+dt), v(t+dt/2)."""
    r, v, a = derivatives
    v_half = v + 0.5 * dt * a
    return _like(derivatives, [r + dt * v_half, v_half, a])


def verlet_drift_position(derivatives: jax.Array, dt) -> jax.Array:
    """r(t+dt) of :func:`verlet_drift` alone (the same expression)."""
    r, v, a = derivatives
    return r + dt * (v + 0.5 * dt * a)


def verlet_kick(drifted: jax.Array, acceleration: jax.Array, dt) -> jax.Array:
    """Second half kick of velocity Verlet."""
    r, v_half, _ = drifted
    return _like(drifted, [r, v_half + 0.5 * dt * acceleration, acceleration])


@dataclass(frozen=True)
class Gear5:
    """The 5th-order Gear predictor-corrector (eqs. 1.6-1.17): carries r, v, a, b, c."""

    name: ClassVar[str] = "gear5"
    order: ClassVar[int] = GEAR_ORDER

    def initial_derivatives(self, acceleration_fn, position, velocity) -> jax.Array:
        return gear_initial_derivatives(acceleration_fn, position, velocity)

    def predict(self, derivatives, dt):
        return gear_predict(derivatives, dt)

    def predicted_position(self, derivatives, dt):
        """The position at which the next step evaluates its forces."""
        return gear_predict_position(derivatives, dt)

    def correct(self, predicted, acceleration, dt):
        return gear_correct(predicted, acceleration, dt)


@dataclass(frozen=True)
class Verlet:
    """Velocity Verlet (for comparison): carries r, v, a."""

    name: ClassVar[str] = "verlet"
    order: ClassVar[int] = VERLET_ORDER

    def initial_derivatives(self, acceleration_fn, position, velocity) -> jax.Array:
        return jnp.stack([position, velocity, acceleration_fn(position, velocity)])

    def predict(self, derivatives, dt):
        return verlet_drift(derivatives, dt)

    def predicted_position(self, derivatives, dt):
        return verlet_drift_position(derivatives, dt)

    def correct(self, predicted, acceleration, dt):
        return verlet_kick(predicted, acceleration, dt)


Integrator = Gear5 | Verlet
INTEGRATORS = {"gear5": Gear5(), "verlet": Verlet()}


def integrator(value) -> Integrator:
    """An integrator object from itself or its name ("gear5", "verlet")."""
    if isinstance(value, Gear5 | Verlet):
        return value
    if isinstance(value, str) and value in INTEGRATORS:
        return INTEGRATORS[value]
    raise InvalidInputError(f"unknown integrator {value!r}; choose from {sorted(INTEGRATORS)}")
