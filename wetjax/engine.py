"""The step: pair geometry, force evaluation and the integrator composed into one pure function.

``make_step(scene)`` assembles the step from exactly the parts the scene names;
``make_unchecked_steps`` arranges the same steps for the forward runner (rebuilds between
``while_loop`` segments instead of a ``cond`` in every step) and ``make_advance`` adds the
block-wise stability check. Per-slot arrays are slot-major, (K, N). Timing of the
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

from . import bridges as bridge_ops
from . import forces as F
from . import integrators, neighbors, pair_adjoint
from .neighbors import gather, slot_differences, slot_distance, slot_sum
from .scene import Scene
from .state import Books, SimState


class PairGeometry(NamedTuple):
    """Geometry of the Dense neighbour slots, all slot-major (K, N) like
    :class:`~wetjax.neighbors.Slots`: partner index, whether the slot is a real pair that can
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


def slot_major(mask):
    """A bridge mask in the state's (N, K) layout as the step's slot-major (K, N) (and back: the
    transpose is its own inverse). None stays None."""
    return None if mask is None else mask.T


def pair_geometry(boundary, position, radius, slots: neighbors.Slots) -> PairGeometry:
    """Geometry of every neighbour slot. ``position`` is (N, 2) or a pair of columns (x, y).

    Per step only the partner's x and y are gathered (the contact distance, reduced radius and
    pairability are the list's :class:`~wetjax.neighbors.Slots`), as separate 1-D arrays: on
    XLA's CPU backend that is several times faster than gathering rows of an (N, 2) array. The
    step passes materialised, contiguous columns (a loop carry): otherwise XLA fuses their
    producer (the Gear predictor) into every gather and recomputes it per slot, and gathers from
    a stride-2 column of an (N, 2) array cost ~20 % more (one-off kernel measurement)."""
    x, y = position if isinstance(position, tuple) else (position[:, 0], position[:, 1])
    j = slots.partner
    dx, dy = slot_differences(boundary, x, y, j)
    r = slot_distance(dx, dy)
    active = slots.pairable
    # radius_j is a gather XLA removes unless a bridge law uses it (Soulie)
    return PairGeometry(j, active, dx, dy, r, slots.contact, slots.reduced_radius,
                        radius[None, :], gather(radius, j))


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
    functions of the pair alone, for :func:`wetjax.pair_adjoint.slot_force_sums`: the total, and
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
    """(bridges formed, ruptures per disk, bridges ruptured) between two slot-major masks.

    Per-disk row sums first (elementwise fusions), then one short reduction: with 64-bit
    integers both counts travel packed in one int64 per disk (formed + ruptured << 32; a disk
    has fewer than 2**31 slots), one reduction instead of two, and int32 per-disk sums instead
    of the int64 that ``jnp.sum`` promotes to."""
    formed_mask = new_bridges & ~old_bridges
    ruptured_mask = old_bridges & ~new_bridges
    ruptured_per_disk = slot_sum(ruptured_mask.astype(jnp.int32))
    if not jax.config.read("jax_enable_x64"):
        formed = jnp.sum(slot_sum(formed_mask.astype(jnp.int32)), dtype=jnp.int32)
        return formed // 2, ruptured_per_disk, jnp.sum(ruptured_per_disk, dtype=jnp.int32) // 2
    wide = jnp.int64
    packed = slot_sum(formed_mask.astype(wide) + (ruptured_mask.astype(wide) << 32))
    total = jnp.sum(packed, dtype=wide)
    formed = (total & 0xFFFFFFFF) // 2
    ruptured = (total >> 32) // 2
    return formed, ruptured_per_disk, ruptured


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
    adjoint: bool = False,
) -> Evaluation:
    """Forces on all disks at (position, velocity). ``old_bridges`` is slot-major (K, N), like
    ``slots``. With ``hysteresis`` the bridge mask is first updated from this geometry
    (formation on contact, rupture beyond S_c); without, the given mask is used as it is.
    ``columns``: the same positions as materialised (x, y) columns, for the pair geometry.
    ``adjoint``: the pair-force sums carry the hand-written reverse mode of
    :mod:`wetjax.pair_adjoint` (same values; reverse mode only, no forward mode)."""
    g = pair_geometry(scene.boundary, position if columns is None else columns, radius, slots)
    zero = jnp.zeros((), position.dtype)

    new_bridges, formed, ruptured, rupture_loss = None, 0, 0, zero
    ruptured_per_disk = None
    if scene.bridges is not None:
        law = scene.bridges
        s = g.r - g.contact
        if hysteresis:
            new_bridges = bridge_ops.update_mask(
                old_bridges, s, g.active, law.rupture_limit(params)
            )
        else:
            new_bridges = old_bridges & g.active

    j = g.partner
    normal_velocity = None
    if scene.damping:
        dvx = velocity[:, 0][None, :] - gather(velocity[:, 0], j)
        dvy = velocity[:, 1][None, :] - gather(velocity[:, 1], j)
        # (v_i - v_j) . e_ij as slot_coefficients computes it, so both paths agree bit for bit
        normal_velocity = (dvx * g.dx + dvy * g.dy) / g.r
    pair = _pair_magnitudes(scene, params, g.r, normal_velocity, g.contact, g.reduced_radius,
                            g.radius_i, g.radius_j, g.active, new_bridges)
    magnitude = pair.magnitude
    energy = jnp.sum(jnp.where(g.active, pair.repulsion_energy, 0.0))
    if scene.bridges is not None:
        u_cap = pair.bridge_energy
        energy = energy + jnp.sum(jnp.where(new_bridges, u_cap, 0.0))
        formed, ruptured_per_disk, ruptured = _bridge_events(old_bridges, new_bridges)
        each = law.rupture_energy(params)
        if each is not None:  # one product instead of a second pass over the slots
            rupture_loss = each * ruptured.astype(position.dtype)
        else:
            ruptured_mask = old_bridges & ~new_bridges
            rupture_loss = 0.5 * jnp.sum(slot_sum(jnp.where(ruptured_mask, u_cap, 0.0)))

    if adjoint:
        # the same sums with the hand-written reverse mode of pair_adjoint (no scatter)
        x, y = columns if columns is not None else (position[:, 0], position[:, 1])
        vx, vy = (velocity[:, 0], velocity[:, 1]) if scene.damping else (None, None)
        constants = (g.contact, g.reduced_radius,
                     *((g.radius_i, g.radius_j) if _uses_radii(scene) else (None, None)))
        sums = pair_adjoint.slot_force_sums(
            functools.partial(slot_coefficients, scene), functools.partial(slot_constants, scene),
            scene.boundary, x, y, vx, vy, j, constants, (g.active, new_bridges), radius, params)
    else:
        # XLA materialises each per-slot coefficient (it holds a division) once for both sums
        sums = pair_adjoint.coefficient_sums(_coefficients(pair, g.r), g.dx, g.dy)
    # the total force is summed as x and y columns (what the fast path's corrector reads; an
    # (N, 2) stack sliced back into columns was two more passes per step)
    force_x, force_y = sums[:2]
    damping_force = jnp.stack(sums[2:], -1) if scene.damping else None
    energy = 0.5 * energy

    def add(columns, extra):
        return columns[0] + extra[:, 0], columns[1] + extra[:, 1]

    body = None
    if scene.body_forces:
        body = sum(b.force(position, mass, params, scene.boundary) for b in scene.body_forces)
        force_x, force_y = add((force_x, force_y), body)
    if scene.drag:
        force_x, force_y = add((force_x, force_y), F.background_drag(velocity, params))
    if scene.boundary.has_walls:
        wall_force, wall_energy = scene.boundary.wall_force(
            position, radius, scene.repulsion, params
        )
        force_x, force_y = add((force_x, force_y), wall_force)
        energy = energy + jnp.sum(jnp.where(mobile, wall_energy, 0.0))

    keep = mobile[:, None]
    force_columns = (jnp.where(mobile, force_x, 0.0), jnp.where(mobile, force_y, 0.0))
    force = jnp.stack(force_columns, -1)
    if body is not None:
        body = jnp.where(keep, body, 0.0)
    if damping_force is not None:
        damping_force = jnp.where(keep, damping_force, 0.0)
    return Evaluation(
        force,
        new_bridges,
        jnp.asarray(formed, jnp.int32),
        jnp.asarray(ruptured, jnp.int32),
        rupture_loss,
        body,
        damping_force,
        magnitude,
        g,
        energy,
        ruptured_per_disk,
        force_columns,
    )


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


def _needs_rebuild(scene: Scene, state: SimState, position, axis_name) -> jax.Array:
    """Whether any disk at ``position`` is more than skin/2 from the last rebuild (shared by the
    batch under vmap with ``axis_name``, so branches and loops stay unbatched)."""
    need = neighbors.moved_beyond(scene.boundary, position, state.reference_position,
                                  0.5 * state.skin)
    if axis_name is not None:
        need = jax.lax.psum(need.astype(jnp.int32), axis_name) > 0
    return need


def _rebuilt_list(scene: Scene, state: SimState, position, slot_major_mask: bool):
    """(list, slot constants, remapped bridge mask, lost bridges) of a rebuild at ``position``;
    the mask keeps the state's layout (slot-major if ``slot_major_mask``)."""
    nbrs = neighbors.rebuild(scene.boundary, state.cutoff, state.skin, position, state.neighbors)
    slots = neighbors.slots(state.radius, state.mobile, nbrs.idx)
    if state.bridges is None:
        return nbrs, slots, None, jnp.int32(0)
    layout = slot_major if slot_major_mask else (lambda m: m)
    mask = bridge_ops.remap(state.neighbors.idx, layout(state.bridges), nbrs.idx)
    lost = ((jnp.sum(state.bridges) - jnp.sum(mask)) // 2).astype(jnp.int32)
    return nbrs, slots, layout(mask), lost


def _maybe_rebuild(scene: Scene, state: SimState, position, axis_name, slot_major_mask=False):
    """Rebuild the neighbour list (and remap the bridges) if any disk moved more than skin/2.
    ``slot_major_mask``: the state's bridge mask is slot-major (K, N) and stays so.

    Returns (list, slot constants, bridge mask, reference positions, rebuilt, lost bridges,
    positions). The positions come out of the ``cond`` as a materialised buffer (copied inside
    each branch), so the force evaluation gathers from them instead of recomputing the predictor
    per slot: ~10 % of a step.

    Under vmap with ``axis_name`` the decision is shared by the batch (a psum), so the rebuild
    stays a real branch instead of a select that would rebuild every step."""
    need = _needs_rebuild(scene, state, position, axis_name)

    def materialised():
        return position[:, 0] + 0.0, position[:, 1] + 0.0

    def rebuild(_):
        nbrs, slots, mask, lost = _rebuilt_list(scene, state, position, slot_major_mask)
        return nbrs, slots, mask, position, jnp.int32(1), lost, materialised()

    def keep(_):
        columns = materialised()
        return (state.neighbors, state.slots, state.bridges, state.reference_position,
                jnp.int32(0), jnp.int32(0), columns)

    return jax.lax.cond(need, rebuild, keep, None)


def _advanced(scene: Scene, state: SimState, params, predicted, columns, nbrs, slots, old_mask,
              reference, rebuilt, lost, adjoint: bool = False, count: bool = True) -> SimState:
    """The state one step on: forces at the predicted positions (``columns``: the same, as
    materialised (x, y) columns) with the given list and bridge mask, then the corrector.
    ``old_mask`` and the returned state's bridges are slot-major (K, N). ``rebuilt``/``lost``
    (None: no rebuild in this step's books) count a rebuild made for this step. Without
    ``count`` the step counter is left to the caller (the fast loops add their n steps at the
    end: one scalar kernel less per step)."""
    dt = params.dt
    by_column = _is_by_column(state.derivatives)
    if by_column:  # (x parts, y parts): the stacks below are fused into their consumers
        position = jnp.stack([predicted[0][0], predicted[1][0]], -1)
        velocity = jnp.stack([predicted[0][1], predicted[1][1]], -1)
    else:
        position, velocity = predicted[0], predicted[1]
    ev = evaluate(scene, params, position, velocity, state.radius, state.mass, state.mobile,
                  slots, old_mask, columns=columns, adjoint=adjoint)
    if by_column:
        derivatives = tuple(integrators.correct(scene.integrator, predicted[c],
                                                ev.force_columns[c] / state.mass, dt)
                            for c in (0, 1))
        new_velocity = jnp.stack([derivatives[0][1], derivatives[1][1]], -1)
    else:
        # the same expression per column as the fast path (bit-identical steps)
        acceleration = jnp.stack([f / state.mass for f in ev.force_columns], -1)
        derivatives = integrators.correct(scene.integrator, predicted, acceleration, dt)
        new_velocity = derivatives[1]
    books = _update_books(scene, state.books, ev, velocity, new_velocity, dt, params, rebuilt,
                          lost)
    return state.replace(
        derivatives=derivatives,
        neighbors=nbrs,
        slots=slots,
        reference_position=reference,
        bridges=ev.bridges,
        ruptures_per_disk=(
            None if ev.bridges is None else state.ruptures_per_disk + ev.ruptured_per_disk
        ),
        time=state.time + dt,
        step=state.step + 1 if count else state.step,
        books=books,
    )


def make_step(scene: Scene, axis_name: str | None = None, checked: bool = True,
              slot_major_state: bool = False, adjoint: bool = False):
    """The compiled-once step ``step(state, params) -> state`` for this scene, with its own
    rebuild decision (a ``lax.cond`` per step). The forward runner's fast path is
    :func:`make_unchecked_steps`; this step is what reverse mode and the checked re-run of a
    doubtful chunk use.

    axis_name: the vmap axis name when the step runs batched, so the batch shares one
    neighbour-rebuild decision.
    checked: freeze the state at the last good step when this step goes bad (non-finite, or a
    disk jumping more than its radius). The runner advances blocks of unchecked steps and
    re-runs a chunk with checked steps only when one of its blocks looks bad (see
    :func:`make_advance`): the per-step check costs ~10 % of a step.
    slot_major_state: the state's bridge mask is slot-major (K, N) in and out, as inside the
    runner's loops (see :func:`make_advance`); otherwise it is the state's (N, K), transposed
    twice per step.
    adjoint: the pair forces carry the reverse-mode rule of :mod:`wetjax.pair_adjoint` (the
    path reverse mode goes through; it has no forward mode).
    """
    layout = (lambda m: m) if slot_major_state else slot_major

    def step(state: SimState, params) -> SimState:
        predicted = integrators.predict(scene.integrator, state.derivatives, params.dt)
        nbrs, slots, old_mask, reference, rebuilt, lost, columns = _maybe_rebuild(
            scene, state, predicted[0], axis_name, slot_major_state)
        new = _advanced(scene, state, params, predicted, columns, nbrs, slots,
                        layout(old_mask), reference, rebuilt, lost, adjoint)
        new = new.replace(bridges=layout(new.bridges))
        # unstable: non-finite values, or a disk jumping more than its radius in one step (the
        # blow-up of a too-large dt, caught long before it overflows to inf)
        if not checked:
            return new
        derivatives = new.derivatives
        jump = jnp.sum((derivatives[0] - state.derivatives[0]) ** 2, axis=-1)
        sane = jnp.all(jump < state.radius**2)
        good = jnp.all(jnp.isfinite(derivatives)) & sane & (state.failed_step < 0)
        out = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), new, state)
        failed = jnp.where(
            state.failed_step >= 0, state.failed_step, jnp.where(good, -1, state.step)
        )
        return out.replace(failed_step=failed.astype(state.failed_step.dtype))

    return step


def make_unchecked_steps(scene: Scene, axis_name: str | None = None):
    """``steps(state, params, n)``: n unchecked steps, the forward runner's fast path.

    Same steps as :func:`make_step` (``checked=False``), arranged so that no step carries a
    ``lax.cond``: an inner ``while_loop`` steps while no disk's next predicted position is more
    than skin/2 from the last rebuild, and an outer loop rebuilds (at those predicted positions,
    as the per-step ``cond`` would) and resumes. The next step's predicted positions are a loop
    carry (two contiguous columns), so the force evaluation gathers from buffers instead of
    recomputing the predictor per slot. In one-off A/B runs this loop alone bought nothing
    measurable against the per-step ``cond`` (506 dry disks, 37 against 36-38 us per step); with
    the slot-major arrays and the carried columns the wet step went 87 -> 47 us.

    Not reverse-differentiable (``while_loop``); reverse mode uses :func:`make_step`. Under vmap
    with ``axis_name`` the batch shares every rebuild decision, so the loops stay unbatched.
    """
    integrator = scene.integrator

    def need_rebuild(state, position):
        return _needs_rebuild(scene, state, position, axis_name)

    def rebuilt(state, columns):
        position = jnp.stack(columns, -1)
        # the mask is slot-major in these loops
        nbrs, slots, mask, lost = _rebuilt_list(scene, state, position, True)
        books = state.books._replace(rebuilds=state.books.rebuilds + 1)
        if mask is not None:
            books = books._replace(lost_bridges=books.lost_bridges + lost)
        return state.replace(neighbors=nbrs, slots=slots, bridges=mask,
                             reference_position=position, books=books)

    def steps(state: SimState, params, n: int) -> SimState:
        dt = params.dt

        def next_columns(state):
            # x and y straight from the derivative columns: no (N, 2) array to slice
            columns = tuple(integrators.predicted_position(integrator, d, dt)
                            for d in state.derivatives)
            return columns, need_rebuild(state, columns)

        def one_step(carry):
            state, columns, k, _ = carry
            predicted = tuple(integrators.predict(integrator, d, dt) for d in state.derivatives)
            new = _advanced(scene, state, params, predicted, columns, state.neighbors,
                            state.slots, state.bridges, state.reference_position, None, None,
                            count=False)
            columns, need = next_columns(new)
            return new, columns, k + 1, need

        def segment(carry):
            state, columns, k, need = carry
            state = jax.lax.cond(need, rebuilt, lambda s, c: s, state, columns)
            return jax.lax.while_loop(lambda c: (c[2] < n) & ~c[3], one_step,
                                      (state, columns, k, jnp.asarray(False)))

        state = _loop_layout(state, by_column=True)
        columns, need = next_columns(state)
        carry = (state, columns, jnp.int32(0), need)
        state = jax.lax.while_loop(lambda c: c[2] < n, segment, carry)[0]
        state = state.replace(step=state.step + n)
        return _state_layout(state)

    return steps


def powers(scene: Scene, ev: Evaluation, v_predicted, v_new, params):
    """(injected, drag, damping) powers at one step; zeros for absent parts."""
    zero = jnp.zeros((), v_new.dtype)
    injected = jnp.sum(ev.body_force * v_new) if ev.body_force is not None else zero
    drag = params.drag * jnp.sum(v_predicted * v_new) if scene.drag else zero
    damping = -jnp.sum(ev.damping_force * v_new) if ev.damping_force is not None else zero
    return injected, drag, damping


def _update_books(scene, books: Books, ev, v_pred, v_new, dt, params, rebuilt, lost) -> Books:
    """The books after one step. Only what the scene can change is touched: a scene without
    body forces, drag, damping or bridges carries those fields through unchanged (they stay 0),
    so it pays for none of their scalar updates (each a kernel of its own in the step)."""
    p_inj, p_drag, p_damp = powers(scene, ev, v_pred, v_new, params)
    trap = lambda prev, now: 0.5 * dt * (prev + now)  # noqa: E731
    changes = {} if rebuilt is None else {"rebuilds": books.rebuilds + rebuilt}
    if scene.bridges is not None:
        changes.update(
            bridges_formed=books.bridges_formed + ev.formed,
            bridges_ruptured=books.bridges_ruptured + ev.ruptured,
            rupture=books.rupture + ev.rupture_loss,
        )
        if lost is not None:
            changes["lost_bridges"] = books.lost_bridges + lost
    if ev.body_force is not None:
        changes.update(injected=books.injected + trap(books.power_injected, p_inj),
                       power_injected=p_inj)
    if scene.drag:
        changes.update(drag=books.drag + trap(books.power_drag, p_drag), power_drag=p_drag)
    if ev.damping_force is not None:
        changes.update(damping=books.damping + trap(books.power_damping, p_damp),
                       power_damping=p_damp)
    return books._replace(**changes)


def block_is_sane(start: SimState, end: SimState, axis_name: str | None = None) -> jax.Array:
    """True when a block of unchecked steps from ``start`` to ``end`` is certainly good: finite,
    no disk moved more than its radius over the whole block, no earlier failure. Under vmap with
    ``axis_name`` the answer is shared by the batch (one replica's doubt rejects the block for
    all, and the host re-runs the chunk for all)."""
    moved = jnp.sum((end.derivatives[0] - start.derivatives[0]) ** 2, axis=-1)
    ok = (jnp.all(jnp.isfinite(end.derivatives)) & jnp.all(moved < start.radius**2)
          & (start.failed_step < 0))
    if axis_name is not None:
        ok = jax.lax.psum((~ok).astype(jnp.int32), axis_name) == 0
    return ok


def _block_length(steps: int) -> int:
    """The longest block of at most BLOCK_STEPS steps that divides ``steps``."""
    return max(b for b in range(1, min(steps, BLOCK_STEPS) + 1) if steps % b == 0)


def make_advance(scene: Scene, axis_name: str | None = None, differentiated: bool = False,
                 checked: bool = False, reverse_rules: bool = True):
    """``advance(state, params, steps)``: ``steps`` steps as blocks of unchecked steps; a block
    that fails :func:`block_is_sane` is rejected with a select: the state stays at the block's
    start (the last good state known) and ``failed_step`` is the block's first step. The host
    runner then re-runs its chunk with ``checked=True`` (every step checked, compiled only when
    needed), which stops at the exact bad step and keeps the last good state.

    ``differentiated=True`` (the path reverse mode goes through): the blocks are scans of steps
    with a per-step rebuild ``cond`` (reverse mode cannot go through the fast path's
    ``while_loop``); with ``reverse_rules`` the steps carry the pair rule of
    :mod:`wetjax.pair_adjoint` and the Gear stack as five arrays, without them every step is
    rematerialised (plain autodiff, forward mode possible). A pure run locates a failure to within
    ``BLOCK_STEPS`` steps (``wetjax.run`` finds the exact step). No block-level ``lax.cond``
    either way: linearising one keeps the residuals of both branches, and compiling the checked
    re-run into every chunk cost ~1.5 s of compilation per scene (demo pile, dry: 7.6 against
    6.1 s, one-off measurement)."""
    if checked:
        safe = make_step(scene, axis_name, checked=True, slot_major_state=True)

        def checked_advance(state, params, steps):
            return _scan_steps(safe, state, params, steps)

        return checked_advance

    if differentiated:
        step = make_step(scene, axis_name, checked=False, slot_major_state=True,
                         adjoint=reverse_rules)
        if not reverse_rules:
            # plain autodiff keeps a dozen (K, N) intermediates per step: rematerialise each
            # step. With the pair rule a step's tape is a few (N,) arrays and the list's
            # partner slots, smaller than the step's input state that remat would store.
            step = jax.checkpoint(step)

        def trial_steps(state, params, n):
            return _scan_steps(step, state, params, n, split_stack=reverse_rules)
    else:
        trial_steps = make_unchecked_steps(scene, axis_name)

    def select_advance(state, params, steps):
        block = _block_length(steps)

        def one_block(s, _):
            trial = trial_steps(s, params, block)
            good = block_is_sane(s, trial, axis_name)
            out = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), trial, s)
            failed = jnp.where(s.failed_step >= 0, s.failed_step, jnp.where(good, -1, s.step))
            return out.replace(failed_step=failed.astype(s.failed_step.dtype)), None

        return jax.lax.scan(one_block, state, None, length=steps // block)[0]

    return select_advance


def _loop_layout(state: SimState, split_stack: bool = True, by_column: bool = False
                 ) -> SimState:
    """The state as the loops carry it: the bridge mask slot-major, like the slots (two
    transposes per loop instead of two per step), and with ``split_stack`` the derivative stack
    as its five arrays. The corrector then writes five elementwise outputs instead of one
    concatenate fusion that picks a row per element (forward: wet 35.8 -> 34.7 us per step,
    one-off A/B), and reverse mode has no pads and slices of the stack to transpose.

    ``by_column`` (the forward fast path): the derivatives as (x parts, y parts), each a tuple
    of (N,) arrays. Each corrected column then reads contiguous (N,) columns instead of
    interleaved (N, 2) arrays, and the next predicted x and y read half as many bytes. Whole
    steps, A/B on one core: dry N = 506 56-61 -> 46-53 ns per disk-step, wet 73.5-76 -> 60.6-62;
    no change at 5060 and 50600, where the update is bound by memory bandwidth (one-off runs)."""
    state = state.replace(bridges=slot_major(state.bridges))
    if by_column:
        return state.replace(derivatives=tuple(tuple(d[:, c] for d in state.derivatives)
                                               for c in (0, 1)))
    if split_stack:
        state = state.replace(derivatives=tuple(state.derivatives))
    return state


def _is_by_column(derivatives) -> bool:
    return isinstance(derivatives, tuple) and isinstance(derivatives[0], tuple)


def _state_layout(state: SimState) -> SimState:
    """The inverse of :func:`_loop_layout`."""
    derivatives = state.derivatives
    if _is_by_column(derivatives):
        derivatives = tuple(jnp.stack(parts, -1) for parts in zip(*derivatives, strict=True))
    if isinstance(derivatives, tuple):
        derivatives = jnp.stack(derivatives)
    return state.replace(derivatives=derivatives, bridges=slot_major(state.bridges))


def _scan_steps(step, state, params, n, split_stack: bool = False):
    """n steps of a slot-major ``step`` on a state in the usual layout (see
    :func:`_loop_layout`; the checked step needs the stacked derivatives)."""
    state = _loop_layout(state, split_stack)
    state = jax.lax.scan(lambda s, _: (step(s, params), None), state, None, length=n)[0]
    return _state_layout(state)


BLOCK_STEPS = 32
