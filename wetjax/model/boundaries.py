"""Boundaries: the fully periodic box and the channel of chapter 3 (periodic in x, an immobilized
rough floor made of disks, and a free top or a reflective top wall at height H).

A boundary supplies the displacement ``r_i - r_j`` (minimum image along periodic axes), the
positions handed to the cell list, and -- for the channel with a top wall -- the wall force.
A periodic box has no wall code at all.

:class:`Boundary` names what the engine asks of a boundary; the engine reads only those
attributes and methods, so a boundary of the user's own is a subclass passed to the Scene.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import jax.numpy as jnp

from ..errors import InvalidInputError


def _minimum_image(d, length):
    return d - length * jnp.round(d / length)


class Boundary(abc.ABC):
    """What the engine asks of a boundary (subclass it as a frozen dataclass with a ``width``
    and, where y is periodic, a ``height``). Periodic along x always (the cell list's first
    axis); ``periodic_y`` says whether y wraps too.

    Class-level answers (override as fields or properties): ``has_walls`` -- a wall exerts a
    force, so :meth:`wall_force` joins every force evaluation; ``reflects`` -- a kinematic
    wall, so :meth:`reflect` follows every step; ``top_wall`` -- the height of a top wall
    (profiles bin up to it, disks above it count as escaped) or None; ``bottom_wall`` -- a
    wall at y = 0."""

    has_walls = False
    reflects = False
    top_wall = None
    bottom_wall = False
    periodic_y = True

    def periodic(self, axis: int) -> bool:
        """Whether positions wrap along ``axis`` (0: x, 1: y)."""
        return axis == 0 or bool(self.periodic_y)

    @property
    @abc.abstractmethod
    def area(self) -> float:
        """The area disks live in (the denominator of the mean stress)."""

    @abc.abstractmethod
    def displacement_xy(self, dx, dy):
        """The components of r_i - r_j from raw differences (minimum image where periodic)."""

    def displacement(self, ra, rb):
        dx, dy = self.displacement_xy(ra[..., 0] - rb[..., 0], ra[..., 1] - rb[..., 1])
        return jnp.stack([dx, dy], axis=-1)

    @abc.abstractmethod
    def cell_positions(self, position):
        """Positions inside ``cell_box``, as the cell list expects them."""

    @property
    @abc.abstractmethod
    def cell_box(self) -> tuple[float, float]:
        """The (x, y) extent of the cell list."""

    @property
    def shortest_periodic_length(self) -> float:
        """The shortest period (the neighbour cutoff must stay below half of it)."""
        return float(self.width)

    def wall_force(self, position, radius, law, params):
        """((N, 2) force on each disk from the walls, wall energy per disk): called when
        ``has_walls``."""
        raise NotImplementedError(f"{type(self).__name__} has walls but no wall_force")

    def wall_height(self, params=None):
        """The top wall's height (None without one): ``top_wall``, moved by the traced
        ``params.top_wall_shift`` when ``params`` are given (x + 0.0 is x: a zero shift is the
        static wall bit for bit)."""
        if params is None or self.top_wall is None:
            return self.top_wall
        return self.top_wall + params.top_wall_shift

    def reflect(self, x_parts, y_parts, radius, params=None):
        """A kinematic wall applied to a corrected step (called when ``reflects``): the
        x and y columns' derivatives, returned changed."""
        return x_parts, y_parts


@dataclass(frozen=True)
class PeriodicBox(Boundary):
    """Box periodic in x and y, ``width`` x ``height`` (height defaults to width)."""

    width: float
    height: float | None = None

    def __post_init__(self):
        if self.height is None:
            object.__setattr__(self, "height", self.width)
        for name in ("width", "height"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and value > 0 and value < float("inf")):
                raise InvalidInputError(f"PeriodicBox.{name} must be a finite number > 0")

    @property
    def area(self) -> float:
        return float(self.width) * float(self.height)

    def displacement_xy(self, dx, dy):
        """Minimum-image components of r_i - r_j."""
        return _minimum_image(dx, self.width), _minimum_image(dy, self.height)

    def cell_positions(self, position):
        """Positions folded into the box, as the cell list expects them."""
        box = jnp.asarray([self.width, self.height], dtype=position.dtype)
        return jnp.mod(position, box)

    @property
    def cell_box(self):
        return (float(self.width), float(self.height))

    @property
    def shortest_periodic_length(self) -> float:
        return float(min(self.width, self.height))


@dataclass(frozen=True)
class Channel(Boundary):
    """Channel periodic in x (``width`` = L), open in y.

    The floor is made of immobilized disks (``Particles.mobile == False``). ``top_wall`` is the
    height H of the top wall, or None for a free top. ``wall`` says what the top wall does:
    ``"soft"`` pushes with the disks' repulsion law (a disk against a disk of infinite radius),
    ``"specular"`` turns back a disk that touches it (y + R > H) moving up, ``v_y -> -v_y``, and
    ``"bounce_back"`` reverses its whole velocity, ``v -> -v`` (a no-slip reflection; see
    :meth:`reflect`). A soft wall lets a disk's centre pass the wall line when its normal
    kinetic energy exceeds the barrier at full overlap, A R^2.5 / 1.5 (75 for a small disk at
    A = 1e3, 173 for a large one: a hot granular gas reaches it); a kinematic wall holds every
    disk below it.
    ``cell_height`` bounds the region the cell list covers; disks above it are still found (their
    cell index is clipped), just less efficiently. ``bottom_wall`` adds a flat soft wall at
    y = 0 (while a pile sediments, and under the immobilized floor to catch disks that tunnel
    between floor disks).
    """

    width: float
    top_wall: float | None = None
    cell_height: float | None = None
    bottom_wall: bool = False
    wall: str = "soft"

    WALLS = ("soft", "specular", "bounce_back")

    def __post_init__(self):
        if not (isinstance(self.width, int | float) and 0 < self.width < float("inf")):
            raise InvalidInputError("Channel.width must be a finite number > 0")
        if self.top_wall is not None and not (0 < self.top_wall < float("inf")):
            raise InvalidInputError("Channel.top_wall must be a finite height > 0 or None")
        if self.wall not in self.WALLS:
            raise InvalidInputError(f"Channel.wall must be one of {self.WALLS}, got {self.wall!r}")
        if self.cell_height is None:
            object.__setattr__(
                self, "cell_height", float(self.top_wall) if self.top_wall else float(self.width)
            )

    @property
    def has_walls(self) -> bool:
        """Whether a wall exerts a force (a soft top wall or the bottom wall)."""
        return (self.top_wall is not None and self.wall == "soft") or self.bottom_wall

    @property
    def reflects(self) -> bool:
        """Whether the top wall is kinematic (a reflection after each step, no force)."""
        return self.top_wall is not None and self.wall != "soft"

    def reflect(self, x_parts, y_parts, radius, params=None):
        """The kinematic top wall applied to a corrected step: each disk whose rim is beyond the
        wall (y + R > H) and that moves up is turned back, ``v_y -> -v_y`` (specular) or
        ``v -> -v`` (bounce-back), where it is (it overshoots the wall by less than v dt). It is
        not mirrored back below the wall: a disk rising into the wall is pushed by the disks
        beneath it, and mirroring it by 2 (y + R - H) deepens those overlaps and creates energy
        (+4.5 % of a hot dense layer's energy in t = 2 at dt = 1e-4, against +0.06 % turned in
        place; tests/test_channel.py::test_kinematic_wall_makes_no_energy). Its higher
        derivatives along the reversed components restart cold (b = c = 0; the acceleration is
        kept). ``x_parts``, ``y_parts``: the Gear (or Verlet) derivatives of the x and y
        columns, (k, N) stacks or tuples of k (N,) arrays. Kinetic and potential energy are
        unchanged by either rule. The wall stands at :meth:`wall_height` (``params``: the
        traced shift)."""
        limit = self.wall_height(params) - radius
        hit = (y_parts[0] > limit) & (y_parts[1] > 0)

        def turned(parts):
            # parts: a (k, N) stack or a tuple of k (N,) arrays (the loops' by-column layout)
            out = [parts[0], jnp.where(hit, -parts[1], parts[1])]
            out += [parts[2]] if len(parts) > 2 else []
            out += [jnp.where(hit, 0.0, p) for p in parts[3:]]
            return tuple(out) if isinstance(parts, tuple) else jnp.stack(out)

        y_parts = turned(y_parts)
        if self.wall == "bounce_back":
            x_parts = turned(x_parts)
        return x_parts, y_parts

    @property
    def area(self) -> float:
        return float(self.width) * float(self.top_wall if self.top_wall else self.cell_height)

    @property
    def height(self) -> float:
        return float(self.top_wall if self.top_wall else self.cell_height)

    periodic_y = False

    def displacement_xy(self, dx, dy):
        return _minimum_image(dx, self.width), dy

    def cell_positions(self, position):
        x = jnp.mod(position[:, 0], self.width)
        # clip keeps neighbours neighbours: it only shortens distances along y
        y = jnp.clip(position[:, 1], 0.0, self.cell_height * (1.0 - 1e-12))
        return jnp.stack([x, y], axis=-1)

    @property
    def cell_box(self):
        return (float(self.width), float(self.cell_height))

    def wall_force(self, position, radius, law, params):
        """Force on each disk from the walls (a disk-wall pair is a disk against a disk of
        infinite radius: contact = R, reduced radius = R) and the wall energy per disk."""
        fy = jnp.zeros_like(position[:, 1])
        energy = jnp.zeros_like(fy)
        if self.top_wall is not None and self.wall == "soft":
            magnitude, e = law.pair(self.wall_height(params) - position[:, 1], radius, radius,
                                    params)
            fy, energy = fy - magnitude, energy + e
        if self.bottom_wall:
            magnitude, e = law.pair(position[:, 1], radius, radius, params)
            fy, energy = fy + magnitude, energy + e
        return jnp.stack([jnp.zeros_like(fy), fy], axis=-1), energy


def tallest(boundaries):
    """The boundary with the tallest cell (channels), for one batched program over replicas
    whose preparations made boundaries of different heights (all must share the width)."""
    return max(boundaries, key=lambda b: b.cell_box[1])
