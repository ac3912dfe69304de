"""One force evaluation: pair geometry of the Dense neighbour slots, the scene's force laws on
every slot, body forces, drag and walls (thesis eqs. 1.1, 1.5, 4.1, 4.3, section 1.2).

``evaluate`` is assembled from exactly the parts the scene names (a dry scene traces no bridge
code, a periodic box no wall code). Per-slot arrays are slot-major, (K, N). Timing of the
bridge decisions (a deliberate choice, see docs/design.md): the mask is updated from the
*predicted* geometry of the step, immediately before the force of that same step is evaluated
with it. A bridge therefore pulls from the first force evaluation at contact and stops pulling at
the first evaluation beyond S_c -- no one-step lag. Because the bridge energy is
``f_LB min(s, S_c)`` (continuous at contact and at S_c), a rupture removes exactly ``f_LB S_c``
and the remaining energy error of switching the pull on and off is integration error.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..model import bridges as bridge_ops
from ..model import forces as F
from ..model.scene import Scene
from . import neighbors, pair_adjoint
from .layouts import slot_major
from .neighbors import gather, slot_differences, slot_distance, slot_sum
from .state import SimState


class PairGeometry(NamedTuple):
    """Geometry of the Dense neighbour slots, all slot-major (K, N) like
    :class:`~wetjax.sim.neighbors.Slots`: partner index, whether the slot is a real pair that can
    act (at least one disk mobile), the components of r_i - r_j, the distance, the contact
    distance, the reduced radius and both radii."""

    partner: jax.Array
    active: jax.Array
    dx: jax.Array
    dy: jax.Array
    r: jax.Array
    contact: jax.Array
    reduced_radius: jax.Array
    radius_i: jax.Array
    radius_j: jax.Array


def pair_geometry(boundary, position, radius, slots: neighbors.Slots, owner=None) -> PairGeometry:
    """Geometry of every neighbour slot. ``position`` is (N, 2) or a pair of columns (x, y).
    ``owner``: the disk of each column where the columns are not the disks themselves (the
    overflow block of :class:`~wetjax.sim.neighbors.TwoLevelSlots`).

    Per step only the partner's x and y are gathered (the contact distance, reduced radius and
    pairability are the list's :class:`~wetjax.sim.neighbors.Slots`), as separate 1-D arrays: on
    XLA's CPU backend that is several times faster than gathering rows of an (N, 2) array. The
    step passes materialised, contiguous columns (a loop carry): otherwise XLA fuses their
    producer (the Gear predictor) into every gather and recomputes it per slot, and gathers from
    a stride-2 column of an (N, 2) array are slower."""
    x, y = position if isinstance(position, tuple) else (position[:, 0], position[:, 1])
    j = slots.partner
    if owner is None:
        dx, dy = slot_differences(boundary, x, y, j)
        radius_i = radius[None, :]
    else:
        dx, dy = boundary.displacement_xy(gather(x, owner)[None, :] - gather(x, j),
                                          gather(y, owner)[None, :] - gather(y, j))
        radius_i = gather(radius, owner)[None, :]
    r = slot_distance(dx, dy)
    active = slots.pairable
    # radius_j is a gather XLA removes unless a bridge law uses it (Soulie)
    return PairGeometry(j, active, dx, dy, r, slots.contact, slots.reduced_radius,
                        radius_i, gather(radius, j))


def _single_geometry(g: PairGeometry) -> PairGeometry:
    """The pair geometry in float32 for the mixed precision mode: differences computed in float64
    (minimum image included) and then rounded, so a disk's position is never rounded, only the
    short vector to its partner (relative error 6e-8 of a distance ~1)."""
    f32 = jnp.float32
    dx, dy = g.dx.astype(f32), g.dy.astype(f32)

    def cast(a):
        return None if a is None else a.astype(f32)

    return g._replace(dx=dx, dy=dy, r=slot_distance(dx, dy), contact=cast(g.contact),
                      reduced_radius=cast(g.reduced_radius), radius_i=cast(g.radius_i),
                      radius_j=cast(g.radius_j))


class Evaluation(NamedTuple):
    """Everything one force evaluation produces. Fields a caller does not use are removed by XLA.

    force: (N, 2) total force (mobile disks; zero on immobile ones).
    bridges: (K, N) updated mask, slot-major (None in a dry scene).
    formed, ruptured: numbers of bridges formed / ruptured in this evaluation.
    rupture_loss: bridge energy removed by the ruptures (f_LB S_c each, minimal model).
    body_force, damping_force: (N, 2) parts of the force (for the energy books; None if absent).
    pair_magnitude: (K, N) total central pair force magnitude along e_ij (for the stress).
    pair_energy: total pair + bridge + wall potential energy.
    force_columns: the x and y columns of ``force``.
    potential_energy_size: the sum of the sizes |u| of the terms of ``potential_energy`` (the
    scale of the energy-growth check).
    """

    force: jax.Array
    bridges: jax.Array | None
    formed: jax.Array
    ruptured: jax.Array
    rupture_loss: jax.Array
    body_force: jax.Array | None
    damping_force: jax.Array | None
    pair_magnitude: jax.Array
    geometry: PairGeometry
    potential_energy: jax.Array
    ruptured_per_disk: jax.Array | None
    force_columns: tuple[jax.Array, jax.Array]
    potential_energy_size: jax.Array


class PairMagnitudes(NamedTuple):
    """Per-slot (K, N) magnitudes along e_ij of one force evaluation: the total central force,
    its damping part (None without damping), the repulsion energy and the bridge energy (None in
    a dry scene); energies unmasked."""

    magnitude: jax.Array
    damping: jax.Array | None
    repulsion_energy: jax.Array
    bridge_energy: jax.Array | None


def _pair_magnitudes(scene: Scene, params, r, normal_velocity, contact, reduced_radius,
                     radius_i, radius_j, active, bridges) -> PairMagnitudes:
    """The force laws of the scene on every slot (repulsion on pairable slots, the bridge pull
    on bridged ones, normal damping on overlapping ones): thesis eqs. 1.1, 4.3, section 1.2.
    ``normal_velocity``: (v_i - v_j) . e_ij (None without damping)."""
    f_rep, u_rep = scene.repulsion.pair(r, contact, reduced_radius, params)
    magnitude = jnp.where(active, f_rep, 0.0)
    u_cap = None
    if scene.bridges is not None:
        f_cap, u_cap = scene.bridges.pair(r - contact, radius_i, radius_j, params)
        magnitude = magnitude - jnp.where(bridges, f_cap, 0.0)
    damp = None
    if scene.damping:
        touching = active & (r < contact)
        damp = jnp.where(touching, F.normal_damping(normal_velocity, contact, params), 0.0)
        magnitude = magnitude + damp
    return PairMagnitudes(magnitude, damp, u_rep, u_cap)


def _uses_radii(scene: Scene) -> bool:
    """Whether the scene's bridge law reads the two radii of a pair (not only their sum)."""
    return scene.bridges is not None and scene.bridges.uses_radii


def slot_coefficients(scene: Scene, r, w, constants, masks, params):
    """Per-slot coefficients ``c = magnitude / r`` (force on i = sum_k c (r_i - r_j)) as
    functions of the pair alone, for :func:`wetjax.sim.pair_adjoint.slot_force_sums`: the total, and
    the damping part when the scene damps. ``w = (v_i - v_j) . (r_i - r_j)``; constants:
    :func:`slot_constants`; masks: (pairable, bridges)."""
    contact, reduced_radius, radius_i, radius_j = constants
    active, bridges = masks
    pair = _pair_magnitudes(scene, params, r, None if w is None else w / r, contact,
                            reduced_radius, radius_i, radius_j, active, bridges)
    return _coefficients(pair, r)


def _coefficients(pair: PairMagnitudes, r):
    """(total,) or (total, damping) magnitudes divided by the distance."""
    if pair.damping is None:
        return (pair.magnitude / r,)
    return pair.magnitude / r, pair.damping / r


def slot_constants(scene: Scene, radius, partner):
    """The float per-slot constants :func:`slot_coefficients` reads: (contact distance, reduced
    radius, radius_i, radius_j), the two radii only where the bridge law uses them (else None).
    Recomputed by the reverse pass of the pair forces instead of being stored per step."""
    contact, reduced_radius = neighbors.pair_constants(radius, partner)
    if not _uses_radii(scene):
        return contact, reduced_radius, None, None
    return contact, reduced_radius, radius[None, :], gather(radius, partner)


def _bridge_events(old_bridges, new_bridges):
    """(slots with a bridge formed, ruptures per column, slots with a bridge ruptured) between
    two slot-major masks; each pair counts at both its slots (the caller halves the totals).

    Per-column row sums first (elementwise fusions), then one short reduction: with 64-bit
    integers both counts travel packed in one int64 per column (formed + ruptured << 32; a disk
    has fewer than 2**31 slots), one reduction instead of two, and int32 per-column sums instead
    of the int64 that ``jnp.sum`` promotes to."""
    formed_mask = new_bridges & ~old_bridges
    ruptured_mask = old_bridges & ~new_bridges
    ruptured_per_column = slot_sum(ruptured_mask.astype(jnp.int32))
    if not jax.config.read("jax_enable_x64"):
        formed = jnp.sum(slot_sum(formed_mask.astype(jnp.int32)), dtype=jnp.int32)
        return formed, ruptured_per_column, jnp.sum(ruptured_per_column, dtype=jnp.int32)
    wide = jnp.int64
    packed = slot_sum(formed_mask.astype(wide) + (ruptured_mask.astype(wide) << 32))
    total = jnp.sum(packed, dtype=wide)
    return total & 0xFFFFFFFF, ruptured_per_column, total >> 32


class _Block(NamedTuple):
    """What the force laws give on one block of slots (see :func:`_slot_block`)."""

    geometry: PairGeometry
    bridges: jax.Array | None
    pair: PairMagnitudes
    coefficients: tuple
    dx: jax.Array
    dy: jax.Array
    energy: jax.Array
    energy_size: jax.Array
    formed: jax.Array
    ruptured_per_column: jax.Array | None
    ruptured: jax.Array
    rupture_loss: jax.Array


def _slot_block(scene: Scene, params, g: PairGeometry, velocity, old_bridges, hysteresis: bool,
                single: bool, owner=None) -> _Block:
    """The bridge update and the force laws on one block of slots with geometry ``g``: the new
    mask, the per-slot magnitudes and coefficients, and the block's energies and bridge events
    (counted per slot: halved by the caller). ``owner``: as for :func:`pair_geometry`."""
    wide = g.dx.dtype  # energies are summed in the state's precision
    gp, pp = (_single_geometry(g), params.astype(jnp.float32)) if single else (g, params)
    new_bridges = None
    if scene.bridges is not None:
        if hysteresis:
            new_bridges = bridge_ops.update_mask(old_bridges, gp.r - gp.contact, g.active,
                                                 scene.bridges.rupture_limit(pp))
        else:
            new_bridges = old_bridges & g.active
    normal_velocity = None
    if scene.damping:
        vx, vy = velocity[:, 0], velocity[:, 1]
        vxi, vyi = (vx, vy) if owner is None else (gather(vx, owner), gather(vy, owner))
        dvx = vxi[None, :] - gather(vx, g.partner)
        dvy = vyi[None, :] - gather(vy, g.partner)
        if single:
            dvx, dvy = dvx.astype(jnp.float32), dvy.astype(jnp.float32)
        # (v_i - v_j) . e_ij as slot_coefficients computes it, so both paths agree bit for bit
        normal_velocity = (dvx * gp.dx + dvy * gp.dy) / gp.r
    pair = _pair_magnitudes(scene, pp, gp.r, normal_velocity, gp.contact, gp.reduced_radius,
                            gp.radius_i, gp.radius_j, g.active, new_bridges)
    energy = jnp.sum(jnp.where(g.active, pair.repulsion_energy, 0.0), dtype=wide)
    # the sum of the terms' sizes: repulsion and (negative, in overlap) bridge energies cancel
    # in a resting wet pile, so |energy| is no measure of the energies involved
    energy_size = jnp.sum(jnp.where(g.active, jnp.abs(pair.repulsion_energy), 0.0), dtype=wide)
    zero = jnp.zeros((), wide)
    formed = ruptured = jnp.int32(0)
    ruptured_per_column, rupture_loss = None, zero
    if scene.bridges is not None:
        u_cap = pair.bridge_energy
        energy = energy + jnp.sum(jnp.where(new_bridges, u_cap, 0.0), dtype=wide)
        energy_size = energy_size + jnp.sum(jnp.where(new_bridges, jnp.abs(u_cap), 0.0),
                                            dtype=wide)
        formed, ruptured_per_column, ruptured = _bridge_events(old_bridges, new_bridges)
        if scene.bridges.rupture_energy(params) is None:
            ruptured_mask = old_bridges & ~new_bridges
            rupture_loss = jnp.sum(slot_sum(jnp.where(ruptured_mask, u_cap, 0.0)), dtype=wide)
    return _Block(g, new_bridges, pair, _coefficients(pair, gp.r), gp.dx, gp.dy, energy,
                  energy_size, formed, ruptured_per_column, ruptured, rupture_loss)


def evaluate(
    scene: Scene,
    params,
    position,
    velocity,
    radius,
    mass,
    mobile,
    slots: neighbors.Slots,
    old_bridges,
    hysteresis: bool = True,
    columns: tuple[jax.Array, jax.Array] | None = None,
    pair_rule: bool = False,
) -> Evaluation:
    """Forces on all disks at (position, velocity). ``old_bridges`` is slot-major (K, N), like
    ``slots``; with :class:`~wetjax.sim.neighbors.TwoLevelSlots` (the forward fast path) it is
    their (main, overflow) pair, and so are the returned ``bridges`` (``geometry`` and
    ``pair_magnitude`` are then the main block's). With ``hysteresis`` the bridge mask is first
    updated from this geometry (formation on contact, rupture beyond S_c); without, the given
    mask is used as it is.
    ``columns``: the same positions as materialised (x, y) columns, for the pair geometry.
    ``pair_rule``: the pair-force sums carry the hand-written reverse mode of
    :mod:`wetjax.sim.pair_adjoint` (same values; reverse mode only, no forward mode)."""
    two_level = isinstance(slots, neighbors.TwoLevelSlots)
    if two_level and pair_rule:
        raise ValueError("the two-level slots are for the forward fast path only")
    at = position if columns is None else columns
    wide = position.dtype
    # mixed precision: the pair laws in float32 on float64 differences (the periodic wrap and
    # the state stay float64), each disk's slot sum converted to float64 once (a conversion
    # per slot cost more than it saved); the hand-written reverse mode keeps float64 throughout
    # (gradients are accuracy work)
    single = scene.dtype == "mixed" and not pair_rule
    blocks = _blocks(scene, params, at, radius, velocity, slots, old_bridges, hysteresis, single)
    block = blocks[0]
    g = block.geometry
    energy = sum(b.energy for b in blocks)
    energy_size = sum(b.energy_size for b in blocks)
    new_bridges, formed, ruptured, rupture_loss, ruptured_per_disk = _bridge_changes(
        scene, params, blocks, slots, position.dtype)
    if pair_rule:
        sums = _pair_rule_sums(scene, params, g, position, velocity, columns, radius,
                               new_bridges)
    else:
        sums = _slot_sums(blocks, slots, single, wide)
    magnitude = block.pair.magnitude.astype(wide)
    # the total force is summed as x and y columns (what the fast path's corrector reads; an
    # (N, 2) stack sliced back into columns was two more passes per step)
    force_x, force_y = sums[:2]
    damping_force = jnp.stack(sums[2:], -1) if scene.damping else None
    energy = 0.5 * energy
    energy_size = 0.5 * energy_size
    (force_x, force_y), body, energy, energy_size = _external_forces(
        scene, params, position, velocity, radius, mass, mobile, (force_x, force_y), energy,
        energy_size)
    keep = mobile[:, None]
    force_columns = (jnp.where(mobile, force_x, 0.0), jnp.where(mobile, force_y, 0.0))
    force = jnp.stack(force_columns, -1)
    if body is not None:
        body = jnp.where(keep, body, 0.0)
    if damping_force is not None:
        damping_force = jnp.where(keep, damping_force, 0.0)
    return Evaluation(force, new_bridges, jnp.asarray(formed, jnp.int32),
                      jnp.asarray(ruptured, jnp.int32), rupture_loss, body, damping_force,
                      magnitude, g, energy, ruptured_per_disk, force_columns, energy_size)


def _blocks(scene, params, at, radius, velocity, slots, old_bridges, hysteresis, single):
    """The pair terms of the dense slots (one block), or of the two-level slots' main and
    overflow blocks."""
    if isinstance(slots, neighbors.TwoLevelSlots):
        main_bridges, over_bridges = (None, None) if old_bridges is None else old_bridges
        return (_slot_block(scene, params, pair_geometry(scene.boundary, at, radius,
                                                         slots.main),
                            velocity, main_bridges, hysteresis, single),
                _slot_block(scene, params, pair_geometry(scene.boundary, at, radius,
                                                         slots.overflow, slots.owner),
                            velocity, over_bridges, hysteresis, single, slots.owner))
    return (_slot_block(scene, params, pair_geometry(scene.boundary, at, radius, slots),
                        velocity, old_bridges, hysteresis, single),)


def _bridge_changes(scene, params, blocks, slots, dtype):
    """(new mask, bridges formed, ruptured, energy lost to ruptures, ruptures per disk) of a
    step (eq. 1.11's hysteresis); a dry scene's: (None, 0, 0, 0, None)."""
    if scene.bridges is None:
        return None, 0, 0, jnp.zeros((), dtype), None
    two_level = len(blocks) == 2
    block = blocks[0]
    new_bridges = block.bridges if not two_level else (block.bridges, blocks[1].bridges)
    formed = sum(b.formed for b in blocks) // 2
    ruptured = sum(b.ruptured for b in blocks) // 2
    ruptured_per_disk = block.ruptured_per_column
    if two_level:
        ruptured_per_disk = ruptured_per_disk + _folded(blocks[1].ruptured_per_column,
                                                        slots.fold)
    each = scene.bridges.rupture_energy(params)
    if each is not None:  # one product instead of a second pass over the slots
        rupture_loss = each * ruptured.astype(dtype)
    else:
        rupture_loss = 0.5 * sum(b.rupture_loss for b in blocks)
    return new_bridges, formed, ruptured, rupture_loss, ruptured_per_disk


def _pair_rule_sums(scene, params, g, position, velocity, columns, radius, new_bridges):
    """The pair-force sums with the hand-written reverse mode of pair_adjoint (no scatter)."""
    x, y = columns if columns is not None else (position[:, 0], position[:, 1])
    vx, vy = (velocity[:, 0], velocity[:, 1]) if scene.damping else (None, None)
    constants = (g.contact, g.reduced_radius,
                 *((g.radius_i, g.radius_j) if _uses_radii(scene) else (None, None)))
    return pair_adjoint.slot_force_sums(
        functools.partial(slot_coefficients, scene), functools.partial(slot_constants, scene),
        scene.boundary, x, y, vx, vy, g.partner, constants, (g.active, new_bridges), radius,
        params)


def _slot_sums(blocks, slots, single, wide):
    """Each disk's pair-force sums over its slots (x, y[, damping x, y])."""
    block = blocks[0]
    # XLA materialises each per-slot coefficient (it holds a division) once for both sums
    sums = pair_adjoint.coefficient_sums(block.coefficients, block.dx, block.dy)
    if len(blocks) == 2:
        # each overflow column continues its disk's main sum in slot order: the same
        # additions as the dense (K, N) sum
        over = blocks[1]
        parts = [c * d for c in over.coefficients for d in (over.dx, over.dy)]  # sums' order
        columns = slots.owner.shape[0]
        sums = tuple(
            jnp.where(slots.fold < columns, _folded(neighbors.continued_slot_sum(
                gather(s, slots.owner), p), slots.fold), s)
            for s, p in zip(sums, parts, strict=True))
    if single:
        sums = tuple(a.astype(wide) for a in sums)
    return sums


def _external_forces(scene, params, position, velocity, radius, mass, mobile, force, energy,
                     energy_size):
    """The pair forces ``force`` (x, y columns) plus the body forces, the background drag and
    the walls; ((x, y), body force or None, energy, energy size) with the walls' energies."""
    def add(columns, extra):
        return columns[0] + extra[:, 0], columns[1] + extra[:, 1]

    body = None
    if scene.body_forces:
        body = sum(b.force(position, mass, params, scene.boundary) for b in scene.body_forces)
        force = add(force, body)
    if scene.drag:
        force = add(force, F.background_drag(velocity, params))
    if scene.boundary.has_walls:
        wall_force, wall_energy = scene.boundary.wall_force(
            position, radius, scene.repulsion, params
        )
        force = add(force, wall_force)
        energy = energy + jnp.sum(jnp.where(mobile, wall_energy, 0.0))
        energy_size = energy_size + jnp.sum(jnp.where(mobile, jnp.abs(wall_energy), 0.0))
    return force, body, energy, energy_size


def _folded(per_column, fold):
    """Each disk's entry of a per-overflow-column array (M,), zero for a disk without an overflow
    column (``fold`` = M)."""
    padded = jnp.concatenate([per_column, jnp.zeros((1,), per_column.dtype)])
    return gather(padded, fold)


def evaluate_state(scene: Scene, state: SimState, params) -> Evaluation:
    """Evaluate the forces at the state's own (corrected) positions and velocities with its bridge
    mask held fixed (no formation or rupture). Used by observables and initialisation."""
    return evaluate(
        scene,
        params,
        state.position,
        state.velocity,
        state.radius,
        state.mass,
        state.mobile,
        state.slots,
        slot_major(state.bridges),
        hysteresis=False,
    )


def powers(scene: Scene, ev: Evaluation, v_predicted, v_new, params):
    """(injected, drag, damping) powers at one step; zeros for absent parts."""
    zero = jnp.zeros((), v_new.dtype)
    injected = jnp.sum(ev.body_force * v_new) if ev.body_force is not None else zero
    drag = params.drag * jnp.sum(v_predicted * v_new) if scene.drag else zero
    damping = -jnp.sum(ev.damping_force * v_new) if ev.damping_force is not None else zero
    return injected, drag, damping
