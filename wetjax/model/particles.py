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
    top = boundary.top_wall
    if top is not None and np.any(mobile & (y >= top)):
        k = int(np.flatnonzero(mobile & (y >= top))[0])
        raise InvalidInputError(
            f"disk {k} is centred at y = {y[k]:.4g}, on or above the top wall at H = {top:g}: "
            "raise the wall or move the disk below it")
    if boundary.bottom_wall and np.any(mobile & (y <= 0.0)):
        k = int(np.flatnonzero(mobile & (y <= 0.0))[0])
        raise InvalidInputError(
            f"disk {k} is centred at y = {y[k]:.4g}, on or below the bottom wall at y = 0")



MAX_START_OVERLAP = 0.5
"""The largest overlap of two disks at the start of a run, over the smaller radius: a pile under
load overlaps by ~1e-3, a compressed packing by a few tenths; coincident disks feel no force
(they stay stuck) and an overlap of most of a diameter explodes."""


def worst_overlap(boundary, position, radius) -> tuple[int, int, float, float] | None:
    """The pair (i, j, overlap over the smaller radius, centre distance) that overlaps most, or
    None when no two disks touch. Host numpy over a grid of cells one largest diameter wide
    (O(N)), so a scene file's ``validate`` makes the same start check as a run without
    building a neighbour list. Periodic directions wrap (``boundary.periodic_x`` / ``_y``)."""
    pos = np.asarray(position, float)
    rad = np.asarray(radius, float)
    n = len(pos)
    if n < 2:
        return None
    reach = 2.0 * float(rad.max())
    lo = pos.min(0)
    periods = [boundary.width, boundary.height if boundary.periodic_y else None]
    cells, counts = [], []
    for axis in range(2):
        period = periods[axis]
        if period is not None:
            count = max(int(float(period) // reach), 1)
            cells.append(np.floor(np.mod(pos[:, axis], period) / (period / count)).astype(int)
                         % count)
        else:
            count = int((pos[:, axis].max() - lo[axis]) // reach) + 1
            cells.append(np.floor((pos[:, axis] - lo[axis]) / reach).astype(int))
        counts.append(count)
    key = cells[0] * counts[1] + cells[1]
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    starts = np.searchsorted(sorted_key, np.arange(counts[0] * counts[1]))
    ends = np.searchsorted(sorted_key, np.arange(counts[0] * counts[1]), side="right")
    cap = int((ends - starts).max())
    grid = np.full((counts[0] * counts[1], cap), -1)
    slot = np.arange(n) - starts[sorted_key]
    grid[sorted_key, slot] = order
    grid = grid.reshape(counts[0], counts[1], cap)
    best = None
    seen = set()
    for ox in (-1, 0, 1):
        for oy in (-1, 0, 1):
            shift = (ox % counts[0] if periods[0] else ox, oy % counts[1] if periods[1] else oy)
            if shift in seen:
                continue
            seen.add(shift)
            other = np.full_like(grid, -1)
            if periods[0]:
                other = np.roll(grid, -ox, axis=0)
            elif ox:
                src = slice(1, None) if ox > 0 else slice(None, -1)
                dst = slice(None, -1) if ox > 0 else slice(1, None)
                other[dst] = grid[src]
            else:
                other = grid.copy()
            if periods[1]:
                other = np.roll(other, -oy, axis=1)
            elif oy:
                shifted = np.full_like(other, -1)
                src = slice(1, None) if oy > 0 else slice(None, -1)
                dst = slice(None, -1) if oy > 0 else slice(1, None)
                shifted[:, dst] = other[:, src]
                other = shifted
            a = np.repeat(grid[..., :, None], cap, axis=-1).ravel()
            b = np.repeat(other[..., None, :], cap, axis=-2).ravel()
            keep = (a >= 0) & (b >= 0) & (a < b)
            i, j = a[keep], b[keep]
            if not len(i):
                continue
            d = pos[i] - pos[j]
            for axis in range(2):  # minimum image along the periodic directions
                if periods[axis]:
                    d[:, axis] -= periods[axis] * np.round(d[:, axis] / periods[axis])
            dist = np.sqrt(np.sum(d * d, axis=-1))
            overlap = (rad[i] + rad[j] - dist) / np.minimum(rad[i], rad[j])
            m = int(np.argmax(overlap))
            if overlap[m] > 0 and (best is None or overlap[m] > best[2]):
                best = (int(i[m]), int(j[m]), float(overlap[m]), float(dist[m]))
    return best
