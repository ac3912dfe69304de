"""Stability theory of wet and dry piles (thesis section 2.2).

All angles in radians; units: f_LB = 1 force, mass = disk area.
"""

from __future__ import annotations

import math


def critical_angle(radius: float, gap: float) -> float:
    """theta_c of eq. 2.1: ``sin theta_c = (R + gap/2) / (2R)`` (radians).
    gap = 0.125, R = 0.5: 34.23 deg (isostatic); gap = 0: 30 deg (hyperstatic)."""
    return math.asin((radius + 0.5 * gap) / (2.0 * radius))


def dry_support_forces(mass: float, gravity: float, tilt: float, theta_c: float):
    """(F1, F2) of the dry force balance of section 2.2.2:
    ``F1 = m g sin(theta_c + theta) / sin 2theta_c``,
    ``F2 = m g sin(theta_c - theta) / sin 2theta_c``.
    F2 < 0 (the support would have to pull) means the dry pile yields."""
    s = math.sin(2.0 * theta_c)
    return (
        mass * gravity * math.sin(theta_c + tilt) / s,
        mass * gravity * math.sin(theta_c - tilt) / s,
    )


def critical_gravity(
    layers: int, tilt: float, theta_c: float, mass: float, capillary_force: float = 1.0
) -> float:
    """g_c of eq. 2.6: ``g_c = f / (l m) sin 2theta_c / sin(theta - theta_c)`` (inf for theta <=
    theta_c, where the pile holds for any g)."""
    if tilt <= theta_c:
        return math.inf
    return capillary_force / (layers * mass) * math.sin(2.0 * theta_c) / math.sin(tilt - theta_c)


def normalized_threshold(gravity_c: float, tilt: float, theta_c: float, mass: float) -> float:
    """Left side of eq. 2.7, ``m g_c sin(theta - theta_c) / sin 2theta_c`` (theory: 1/l)."""
    return mass * gravity_c * math.sin(tilt - theta_c) / math.sin(2.0 * theta_c)
