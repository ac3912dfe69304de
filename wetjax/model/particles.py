"""Particle configurations handed to a simulation: positions, radii, species, mobility.

Mass is the disk area (mass per area 1, section 1.2.4). Immobilized disks (``mobile=False``) form
the rough floor of piles and channels: they exert forces but never move.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import InvalidInputError


class Particles(NamedTuple):
    """A host-side (numpy) description of N disks.

    Attributes:
      position: (N, 2) centre positions, in mean diameters.
      radius: (N,) radii.
      species: (N,) integer species labels (0 small, 1 large for bidisperse mixtures).
      mobile: (N,) bool, False for immobilized floor disks.
      velocity: (N, 2) initial velocities (zeros if None).
    """

    position: np.ndarray
    radius: np.ndarray
    species: np.ndarray
    mobile: np.ndarray
    velocity: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(np.shape(self.position)[-2])

    @property
    def mass(self) -> np.ndarray:
        return np.pi * np.asarray(self.radius) ** 2


def make_particles(position, radius, species=None, mobile=None, velocity=None) -> Particles:
    """Build :class:`Particles`, broadcasting a scalar radius and defaulting species 0, mobile."""
    position = np.asarray(position, dtype=float)
    if position.ndim != 2 or position.shape[1] != 2:
        raise InvalidInputError(f"position must have shape (N, 2), got {position.shape}")
    n = position.shape[0]
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (n,)).copy()
    species = np.zeros(n, np.int32) if species is None else np.asarray(species, np.int32)
    mobile = np.ones(n, bool) if mobile is None else np.asarray(mobile, bool)
    if velocity is not None:
        velocity = np.asarray(velocity, dtype=float)
    return Particles(position, radius, species, mobile, velocity)


def validate_particles(particles: Particles, boundary) -> None:
    """Host-side checks: shapes, finite positions, positive radii, no overlapping immobile disks."""
    if not isinstance(particles, Particles):
        raise InvalidInputError(
            f"particles must be wetjax.Particles, got {type(particles).__name__}"
        )
    pos = np.asarray(particles.position, dtype=float)
    rad = np.asarray(particles.radius, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise InvalidInputError(f"position must have shape (N, 2), got {pos.shape}")
    n = pos.shape[0]
    if n < 2:
        raise InvalidInputError("a simulation needs at least two disks")
    for name, arr, shape in (
        ("radius", rad, (n,)),
        ("species", np.asarray(particles.species), (n,)),
        ("mobile", np.asarray(particles.mobile), (n,)),
    ):
        if arr.shape != shape:
            raise InvalidInputError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(pos)):
        raise InvalidInputError("positions contain NaN or inf")
    if not np.all(np.isfinite(rad)) or np.any(rad <= 0):
        bad = int(np.flatnonzero(~(np.isfinite(rad) & (rad > 0)))[0])
        raise InvalidInputError(f"radii must be finite and > 0; disk {bad} has radius {rad[bad]}")
    if particles.velocity is not None:
        vel = np.asarray(particles.velocity, dtype=float)
        if vel.shape != pos.shape or not np.all(np.isfinite(vel)):
            raise InvalidInputError("velocity must be a finite (N, 2) array")
    mobile = np.asarray(particles.mobile, bool)
    if not mobile.any():
        raise InvalidInputError("no disk is mobile")
    _check_walls(pos, mobile, boundary)
    fixed = np.flatnonzero(~mobile)
    if fixed.size > 1:
        p, r = pos[fixed], rad[fixed]
        d = boundary.displacement(p[:, None, :], p[None, :, :])
        dist = np.sqrt(np.sum(np.asarray(d) ** 2, axis=-1))
        overlap = (r[:, None] + r[None, :]) - dist
        np.fill_diagonal(overlap, -np.inf)
        # a floor immobilized after sedimentation keeps its load overlaps (~1e-3); more than 2% of
        # a radius is a construction error
        tol = 2e-2 * float(np.max(r))
        if np.any(overlap > tol):
            i, j = np.unravel_index(int(np.argmax(overlap)), overlap.shape)
            raise InvalidInputError(
                f"immobilized disks {fixed[i]} and {fixed[j]} overlap by {overlap[i, j]:.3g}: "
                "they would push on each other forever"
            )


def _check_walls(pos, mobile, boundary) -> None:
    """A wall pushes a disk back only while the disk's centre is on its side: a mobile disk
    centred beyond the top wall (y >= H) or below the bottom wall (y <= 0) would be driven
    through it, so the start is refused, naming the disk."""
    y = pos[:, 1]
    top = getattr(boundary, "top_wall", None)
    if top is not None and np.any(mobile & (y >= top)):
        k = int(np.flatnonzero(mobile & (y >= top))[0])
        raise InvalidInputError(
            f"disk {k} is centred at y = {y[k]:.4g}, on or above the top wall at H = {top:g}: "
            "raise the wall or move the disk below it")
    if getattr(boundary, "bottom_wall", False) and np.any(mobile & (y <= 0.0)):
        k = int(np.flatnonzero(mobile & (y <= 0.0))[0])
        raise InvalidInputError(
            f"disk {k} is centred at y = {y[k]:.4g}, on or below the bottom wall at y = 0")

