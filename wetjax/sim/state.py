"""The simulation state: one pure-functional pytree.

Every function of the engine takes a :class:`SimState` and returns a new one. The neighbour-list
cutoff and skin are static fields (a state with another cutoff compiles another step).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax_md import dataclasses

from . import layouts
from .neighbors import slots as slot_constants


class Books(NamedTuple):
    """Counters and energy accumulators since the start of the run (scalars).

    Energies: ``injected`` is the work of the body forces; ``rupture`` the energy removed by
    bridge ruptures (exactly f_LB S_c each for the minimal model); ``drag`` and ``damping`` the
    work done against eq. 1.5 and eq. 4.3. Bridge formation books nothing: the bridge energy
    ``f_LB s`` is continuous at contact, and the error of switching the pull on at the first step
    with s <= 0 is integration error (unbiased, shrinking with dt). Powers hold the previous
    step's value for the trapezoidal rule. ``lost_bridges`` must stay 0 (a bridged pair that
    left the neighbour list before rupturing).
    """

    bridges_formed: jax.Array
    bridges_ruptured: jax.Array
    injected: jax.Array
    rupture: jax.Array
    drag: jax.Array
    damping: jax.Array
    power_injected: jax.Array
    power_drag: jax.Array
    power_damping: jax.Array
    rebuilds: jax.Array
    lost_bridges: jax.Array

    @staticmethod
    def zeros(dtype) -> Books:
        i = jnp.zeros((), jnp.int32)
        f = jnp.zeros((), dtype)
        return Books(i, i, f, f, f, f, f, f, f, i, i)

    @property
    def dissipated(self):
        return self.rupture + self.drag + self.damping


@dataclasses.dataclass
class SimState:
    """State of a simulation.

    Attributes:
      derivatives: (k, N, 2) time derivatives r, v, a[, b, c] (k = 5 for Gear, 3 for Verlet);
        positions are unwrapped (periodic images are applied in the displacement). Inside the
        compiled loops another arrangement of the same arrays (``layout``).
      radius, mass, species, mobile: per-disk constants (mass = area).
      neighbors: a ``jax_md.partition.NeighborList`` (Dense format).
      slots: :class:`wetjax.sim.neighbors.Slots`, per-slot constants of that list (partner, contact
        distance, reduced radius); :meth:`replace` refreshes them whenever the list, the radii or
        the mobility change, so they never go stale.
      reference_position: positions at the last neighbour rebuild.
      bridges: (N, K) bool pair mask aligned with ``neighbors.idx`` (None in a dry scene).
      ruptures_per_disk: (N,) bridges each disk has lost so far (None in a dry scene).
      time, step: simulated time and step counter.
      books: :class:`Books`.
      failed_step: -1, or the first step whose result was not finite (the state is then frozen
        at the last good step).
      cutoff, skin: static neighbour-list cutoff (interaction range) and skin.
      layout: static; how ``derivatives`` and ``bridges`` are arranged (:mod:`wetjax.sim.layouts`:
        always ``"stacked"`` outside the compiled loops).
    """

    derivatives: jax.Array
    radius: jax.Array
    mass: jax.Array
    species: jax.Array
    mobile: jax.Array
    neighbors: Any
    reference_position: jax.Array
    bridges: jax.Array | None
    ruptures_per_disk: jax.Array | None
    time: jax.Array
    step: jax.Array
    books: Books
    failed_step: jax.Array
    slots: Any
    cutoff: float = dataclasses.static_field()
    skin: float = dataclasses.static_field()
    layout: str = dataclasses.static_field(default=layouts.STACKED)

    @property
    def position(self) -> jax.Array:
        """([batch,] N, 2) unwrapped positions, in any layout."""
        return layouts.derivative(self.derivatives, self.layout, 0)

    @property
    def velocity(self) -> jax.Array:
        return layouts.derivative(self.derivatives, self.layout, 1)

    @property
    def acceleration(self) -> jax.Array:
        return layouts.derivative(self.derivatives, self.layout, 2)

    @property
    def n(self) -> int:
        """Number of disks."""
        return self.radius.shape[-1]

    @property
    def batched(self) -> bool:
        """Whether the state is a batch of replicas (leading axis on every leaf)."""
        return self.radius.ndim == 2

    def replace(self, **changes) -> SimState:
        """A copy with ``changes``; the slot constants follow a new list, radius or mobility."""
        new = dataclasses.replace(self, **changes)
        if "slots" not in changes and {"neighbors", "radius", "mobile"} & changes.keys():
            new = new.with_slots()
        return new

    def with_slots(self) -> SimState:
        """This state with its slot constants recomputed from its list, radii and mobility."""
        return dataclasses.replace(
            self, slots=slot_constants(self.radius, self.mobile, self.neighbors.idx))
