"""Time-step guard: a stability estimate from the stiffest contact (sections 1.3, 1.3.2).

The contact is treated as an oscillator of reduced mass ``m_eff = m_i m_j / (m_i + m_j)`` and
stiffness ``k = dF/d(delta)`` at the overlap the run is expected to reach: the overlap at which the
law pushes with the largest expected force (f_LB, the weight of the column a floor contact
carries, the drive amplitude) or stores the largest expected kinetic energy of an impact. For the
alpha = 0.5 spring k diverges at contact onset, which is why the expected overlap, not zero, is
used. Dissipative rates (damping eq. 4.3, drag eq. 1.5) add their own limits. A run is refused
when ``omega dt`` exceeds ``MAX_OMEGA_DT``.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidInputError, UnstableTimeStepError
from .parameters import Params, max_value

# Gear-5 on a harmonic oscillator has no sharp stability edge: its amplitude grows by a factor
# per step of 1 + 3.7e-8 at omega dt = 0.1, 1 + 2.3e-6 at 0.2, 1 + 1.2e-4 at 0.4 and 1 + 1e-3 at
# 0.6 (measured, tests/test_integrators.py). Single impacts tolerate far more than enduring
# contacts; the guard refuses omega dt > 0.2, where an enduring contact's oscillation e-folds
# only after ~4e5 steps.
MAX_OMEGA_DT = 0.2


def _scalar_params(params: Params) -> Params:
    return Params(*(max_value(v) for v in params))


def contact_frequency(scene, particles, params: Params) -> tuple[float, str]:
    """The largest angular frequency omega the run is expected to meet, and what sets it."""
    p = _scalar_params(params)
    radius = np.asarray(particles.radius, float)
    mobile = np.asarray(particles.mobile, bool)
    r_small = float(radius[mobile].min())
    m_small = math.pi * r_small**2
    m_eff = 0.5 * m_small
    reduced = 0.5 * r_small
    law = scene.repulsion

    n_mobile = int(mobile.sum())
    n_floor = max(int((~mobile).sum()), 1)
    layers = max(n_mobile / n_floor, 1.0) if n_floor > 1 else float(n_mobile) ** 0.5
    m_large = math.pi * float(radius.max()) ** 2
    forces = {"unit force": 1.0}
    if scene.bridges is not None:
        forces["capillary force"] = float(scene.bridges.contact_force(p))
    for body in scene.body_forces:
        name, value = body.guard_force(layers, m_large, p)
        if name:
            forces[name] = float(value)
    velocity = (
        0.0
        if particles.velocity is None
        else float(np.max(np.linalg.norm(np.asarray(particles.velocity), axis=-1)))
    )
    force_name = max(forces, key=forces.get)
    overlap = law.overlap_for_force(forces[force_name], reduced, p)
    if overlap > r_small:
        raise InvalidInputError(
            f"the {type(law).__name__} repulsion cannot carry the {force_name} "
            f"({forces[force_name]:.3g}): it would need an overlap of {overlap:.3g}, more than "
            f"the smallest radius {r_small:.3g}, so the disks would pass through each other at "
            "any time step; lower the body force or raise the stiffness")
    reason = f"{force_name} {forces[force_name]:.3g}"
    impact = law.overlap_for_energy(0.5 * m_eff * (2.0 * velocity) ** 2, reduced, p)
    if impact > overlap:
        overlap, reason = impact, f"impact at relative speed {2 * velocity:.3g}"
    overlap = max(overlap, 1e-12)
    k = law.stiffness_at(overlap, reduced, p)
    omega = math.sqrt(k / m_eff)
    name = type(law).__name__
    reason = f"{name} contact at overlap {overlap:.3g} ({reason})"
    speed_reason = "initial speed"
    body = _body_speed(scene, particles, p)
    if body[0] > velocity:
        velocity, speed_reason = body
    if velocity > 0:
        impact = law.overlap_for_energy(0.5 * m_eff * (2.0 * velocity) ** 2, reduced, p)
        # an impact must last several steps: the disks close the impact's overlap (at most a
        # radius: beyond it a soft law's barrier is crossed) at their relative speed. For the
        # alpha < 1 spring a deeper overlap is softer, so without this a strong body force
        # (g = 300) would loosen the guard while the disks jump through each other per step.
        # A law that acts beyond contact (Schulz from xi0, Lennard-Jones from its cutoff)
        # decelerates over that range too: without it an impact that stops short of contact
        # would count as closing no distance at all (dt ~ 1e-13)
        reach = (law.range_factor - 1.0) * 4.0 * reduced  # Ri + Rj, monodisperse estimate
        depth = max(min(impact, r_small) + reach, 1e-12)
        rate = 2.0 * velocity / depth
        if rate > omega:
            omega = rate
            reason = (f"impact at relative speed {2 * velocity:.3g} ({speed_reason}) closing "
                      f"an overlap of {depth:.3g}")
    if scene.damping:
        rate = p.damping / (2.0 * r_small * m_eff)
        if rate > omega:
            omega, reason = rate, f"normal damping rate {rate:.3g}"
    if scene.drag and p.drag / m_small > omega:
        omega, reason = p.drag / m_small, f"drag rate {p.drag / m_small:.3g}"
    return omega, reason


def _body_speed(scene, particles, p: Params) -> tuple[float, str]:
    """The speed a body force can give a disk over the extent of the system: free fall under
    g over the mobile disks' height (or the box), the drive's work over half the box length."""
    pos = np.asarray(particles.position, float)
    mobile = np.asarray(particles.mobile, bool)
    if not mobile.any():
        return 0.0, ""
    y = pos[mobile, 1]
    height = max(float(y.max() - y.min()), 1.0)
    radius = np.asarray(particles.radius, float)
    m_small = math.pi * float(radius[mobile].min()) ** 2
    length = float(scene.boundary.width)
    best = (0.0, "")
    for body in scene.body_forces:
        speed, how = body.guard_speed(height, length, m_small, p)
        best = max(best, (float(speed), how))
    return best


def max_stable_time_step(scene, particles, params: Params) -> float:
    """The largest dt the guard accepts for this scene, configuration and parameters."""
    omega, _ = contact_frequency(scene, particles, params)
    return MAX_OMEGA_DT / omega


def check_time_step(scene, particles, params: Params) -> None:
    """Raise :class:`UnstableTimeStepError` if dt exceeds the stability estimate."""
    omega, reason = contact_frequency(scene, particles, params)
    dt = max_value(params.dt)
    safe = MAX_OMEGA_DT / omega
    if dt > safe:
        raise UnstableTimeStepError(
            f"time step dt = {dt:.3g} is beyond the stable limit: the stiffest contact "
            f"({reason}) oscillates with omega = {omega:.4g}, so omega*dt = {omega * dt:.3g} > "
            f"{MAX_OMEGA_DT}. Use dt <= {safe:.3g}.",
            safe_dt=safe,
        )
