"""Scene builders: particle configurations with the boundary they belong to.

Units: mean diameter 1 (R = 0.5 for monodisperse disks), mass = area.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..errors import InvalidInputError
from ..model.boundaries import Channel, PeriodicBox
from ..model.particles import Particles

HEXAGONAL_PACKING = math.pi / (2.0 * math.sqrt(3.0))  # densest packing of equal disks, 0.9069
RSA_REACH = 0.54  # random sequential addition jams near 0.547 (equal disks); stay below


def layer_height(radius: float, gap: float) -> float:
    """Vertical distance between layers of a regular pile: a disk resting in the valley of two
    disks a distance 2R + gap apart (Fig. 2.3)."""
    half = radius + 0.5 * gap
    return math.sqrt((2.0 * radius) ** 2 - half**2)


def regular_pile(
    layers: int,
    per_layer: int = 16,
    gap: float = 0.125,
    radius: float = 0.5,
    extra_disks: Sequence[int] = (),
    holes: Sequence[tuple[int, int]] = (),
    top_wall: float | None = None,
) -> tuple[Particles, Channel]:
    """A monodisperse pile on an immobilized bottom row (chapter 2, Figs. 2.4-2.10).

    ``per_layer`` disks a layer with regular gap ``gap`` (0.125: isostatic, theta_c = 34.22 deg;
    0: hyperstatic, theta_c = 30 deg); the width is ``per_layer (2R + gap)`` (18 for the thesis).
    Layer k (1 = deepest) rests in the valleys of layer k-1. ``extra_disks`` lists slot indices of
    single disks added in layer ``layers + 1`` (Fig. 2.8: one disk on top); ``holes`` lists
    (layer, slot) pairs left empty (Fig. 2.9). Returns (particles, channel).
    """
    if not isinstance(layers, int) or layers < 0:
        raise InvalidInputError("layers must be a non-negative integer")
    if per_layer < 3:
        raise InvalidInputError("a periodic pile needs at least 3 disks a layer")
    if radius <= 0 or gap < 0 or not math.isfinite(gap):
        raise InvalidInputError("radius must be > 0 and gap >= 0")
    spacing = 2.0 * radius + gap
    if spacing >= 4.0 * radius:
        raise InvalidInputError("gap too large: upper disks would fall through the valleys")
    h = layer_height(radius, gap)
    width = per_layer * spacing
    pos, mobile = [], []
    holes = set(map(tuple, holes))
    rows = [(k, range(per_layer)) for k in range(layers + 1)]
    if extra_disks:
        rows.append((layers + 1, sorted(set(extra_disks))))
    for k, slots in rows:
        for i in slots:
            if not 0 <= i < per_layer:
                raise InvalidInputError(f"slot {i} outside 0..{per_layer - 1}")
            if (k, i) in holes:
                continue
            x = (i + 0.5 + 0.5 * (k % 2)) * spacing
            pos.append((x % width, radius + k * h))
            mobile.append(k > 0)
    n = len(pos)
    particles = Particles(
        np.asarray(pos, float),
        np.full(n, radius),
        np.zeros(n, np.int32),
        np.asarray(mobile, bool),
        None,
    )
    height = radius + (layers + 2) * h + 2.0 * radius
    return particles, Channel(width, top_wall=top_wall, cell_height=max(height, width / 2))


def bidisperse_radii(n: int, ratio: float = 1.4) -> tuple[np.ndarray, np.ndarray]:
    """Radii of n disks, half small and half large (alternating), with mean diameter 1."""
    small = 1.0 / (1.0 + ratio)  # mean diameter (2 r_s + 2 r_l)/2 = 1
    species = np.arange(n) % 2
    return np.where(species == 1, ratio * small, small), species.astype(np.int32)


def random_box(
    n: int,
    area_fraction: float,
    *,
    bidisperse: bool = True,
    ratio: float = 1.4,
    seed: int = 0,
    aspect: float = 1.0,
    max_attempts: int = 200_000,
) -> tuple[Particles, PeriodicBox]:
    """Random sequential addition of n disks in a periodic box at the given area fraction
    (section 4.1.1, step 1). Species alternate once a disk is placed. Raises for an area fraction
    beyond what RSA can reach (~0.54); denser packings need compression (growth) after RSA.
    """
    if not (isinstance(n, int) and n >= 2):
        raise InvalidInputError("n must be an integer >= 2")
    if not (0 < area_fraction < HEXAGONAL_PACKING):
        raise InvalidInputError(
            f"area fraction {area_fraction} cannot be packed with disks "
            f"(must lie in (0, {HEXAGONAL_PACKING:.4f}))"
        )
    if area_fraction > RSA_REACH:
        raise InvalidInputError(
            f"area fraction {area_fraction} is beyond random sequential addition (~{RSA_REACH}); "
            "prepare at <= 0.54 and compress"
        )
    if bidisperse:
        radius, species = bidisperse_radii(n, ratio)
    else:
        radius, species = np.full(n, 0.5), np.zeros(n, np.int32)
    area = float(np.sum(np.pi * radius**2)) / area_fraction
    width = math.sqrt(area / aspect)
    box = np.array([width, aspect * width])
    rng = np.random.default_rng(seed)
    pos = np.zeros((n, 2))
    placed = 0
    attempts = 0
    while placed < n:
        attempts += 1
        if attempts > max_attempts:
            raise InvalidInputError(
                f"random sequential addition placed only {placed} of {n} disks at area fraction "
                f"{area_fraction}: lower it"
            )
        trial = rng.random(2) * box
        d = trial - pos[:placed]
        d -= box * np.round(d / box)
        if placed and np.any(np.sum(d * d, 1) < (radius[placed] + radius[:placed]) ** 2):
            continue
        pos[placed] = trial
        placed += 1
    return (
        Particles(pos, radius, species, np.ones(n, bool), None),
        PeriodicBox(float(box[0]), float(box[1])),
    )


def thermal_velocities(particles: Particles, temperature: float, seed: int = 0) -> Particles:
    """Maxwell velocities with ``m <v^2>/2 = temperature`` per disk and zero total momentum."""
    rng = np.random.default_rng(seed)
    m = particles.mass
    v = rng.normal(size=np.shape(particles.position)) * np.sqrt(temperature / m)[:, None]
    v = np.where(np.asarray(particles.mobile)[:, None], v, 0.0)
    mob = np.asarray(particles.mobile)
    v[mob] -= np.sum(m[mob, None] * v[mob], 0) / np.sum(m[mob])
    return particles._replace(velocity=v)
