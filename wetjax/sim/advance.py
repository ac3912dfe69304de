"""The step and the compiled loops of steps: predictor, neighbour rebuild, force evaluation,
corrector and energy books composed into pure functions (section 1.3).

``make_step(scene)`` is one step with its own rebuild decision (reverse mode and the checked
re-run use it); ``make_unchecked_steps`` arranges the same steps for the forward fast path
(rebuilds between ``while_loop`` segments instead of a ``cond`` in every step) and
``make_advance`` adds the block-wise stability check. The loops carry the state in the layouts of
:mod:`wetjax.sim.layouts`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model import bridges as bridge_ops
from ..model.scene import Scene
from . import layouts, neighbors
from .differentiation import Differentiation
from .evaluate import evaluate, powers
from .state import Books, SimState


def _needs_rebuild(scene: Scene, state: SimState, position, axis_name) -> jax.Array:
    """Whether any disk at ``position`` is more than skin/2 from the last rebuild (shared by the
    batch under vmap with ``axis_name``, so branches and loops stay unbatched)."""
    need = neighbors.moved_beyond(scene.boundary, position, state.reference_position,
                                  0.5 * state.skin)
    if axis_name is not None:
        need = jax.lax.psum(need.astype(jnp.int32), axis_name) > 0
    return need


def carried_bridges(state: SimState, new_idx) -> tuple[jax.Array | None, jax.Array]:
    """The state's bridge mask carried over to the slots of a new neighbour list ``new_idx``
    (in the state's layout), and how many bridges were lost on the way (must stay 0)."""
    if state.bridges is None:
        return None, jnp.int32(0)
    orient = layouts.slot_major if layouts.mask_is_slot_major(state.layout) else (lambda m: m)
    mask = bridge_ops.remap(state.neighbors.idx, orient(state.bridges), new_idx)
    lost = ((jnp.sum(state.bridges) - jnp.sum(mask)) // 2).astype(jnp.int32)
    return orient(mask), lost


def _rebuilt_list(scene: Scene, state: SimState, position):
    """(list, slot constants, remapped bridge mask, lost bridges) of a rebuild at ``position``;
    the mask keeps the state's layout."""
    nbrs = neighbors.rebuild(scene.boundary, state.cutoff, state.skin, position, state.neighbors)
    slots = neighbors.slots(state.radius, state.mobile, nbrs.idx)
    mask, lost = carried_bridges(state, nbrs.idx)
    return nbrs, slots, mask, lost


def _maybe_rebuild(scene: Scene, state: SimState, position, axis_name):
    """Rebuild the neighbour list (and remap the bridges, keeping the state's layout) if any disk
    moved more than skin/2.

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
        nbrs, slots, mask, lost = _rebuilt_list(scene, state, position)
        return nbrs, slots, mask, position, jnp.int32(1), lost, materialised()

    def keep(_):
        columns = materialised()
        return (state.neighbors, state.slots, state.bridges, state.reference_position,
                jnp.int32(0), jnp.int32(0), columns)

    return jax.lax.cond(need, rebuild, keep, None)


def _reflected(boundary, derivatives, radius, params):
    """The kinematic top wall on a corrected stack ((k, N, 2) or, in the split layout, a tuple
    of k (N, 2) arrays)."""
    if isinstance(derivatives, tuple):
        x, y = boundary.reflect(jnp.stack([d[:, 0] for d in derivatives]),
                                jnp.stack([d[:, 1] for d in derivatives]), radius, params)
        return tuple(jnp.stack([x[k], y[k]], -1) for k in range(len(derivatives)))
    x, y = boundary.reflect(derivatives[..., 0], derivatives[..., 1], radius, params)
    return jnp.stack([x, y], -1)


def _advanced(scene: Scene, state: SimState, params, predicted, columns, nbrs, slots, old_mask,
              reference, rebuilt, lost, pair_rule: bool = False, count: bool = True) -> SimState:
    """The state one step on: forces at the predicted positions (``columns``: the same, as
    materialised (x, y) columns) with the given list and bridge mask, then the corrector.
    ``old_mask`` and the returned state's bridges are slot-major (K, N). ``rebuilt``/``lost``
    (None: no rebuild in this step's books) count a rebuild made for this step. Without
    ``count`` the step counter is left to the caller (the fast loops add their n steps at the
    end: one scalar kernel less per step)."""
    dt = params.dt
    integrator = scene.integrator
    by_column = state.layout == layouts.BY_COLUMN
    if by_column:  # (x parts, y parts): the stacks below are fused into their consumers
        position = jnp.stack([predicted[0][0], predicted[1][0]], -1)
        velocity = jnp.stack([predicted[0][1], predicted[1][1]], -1)
    else:
        position, velocity = predicted[0], predicted[1]
    ev = evaluate(scene, params, position, velocity, state.radius, state.mass, state.mobile,
                  slots, old_mask, columns=columns, pair_rule=pair_rule)
    if by_column:
        derivatives = tuple(integrator.correct(predicted[c], ev.force_columns[c] / state.mass, dt)
                            for c in (0, 1))
        if scene.boundary.reflects:
            derivatives = scene.boundary.reflect(*derivatives, state.radius, params)
        new_velocity = jnp.stack([derivatives[0][1], derivatives[1][1]], -1)
    else:
        # the same expression per column as the fast path (bit-identical steps)
        acceleration = jnp.stack([f / state.mass for f in ev.force_columns], -1)
        derivatives = integrator.correct(predicted, acceleration, dt)
        if scene.boundary.reflects:
            derivatives = _reflected(scene.boundary, derivatives, state.radius, params)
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


def _keep_if(good, trial: SimState, start: SimState) -> SimState:
    """``trial`` where ``good``, else ``start`` marked failed at its step (unless it had failed
    already): how a step or a block that went bad is rejected, with a select."""
    out = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), trial, start)
    failed = jnp.where(start.failed_step >= 0, start.failed_step,
                       jnp.where(good, -1, start.step))
    return out.replace(failed_step=failed.astype(start.failed_step.dtype))


def _maybe_sample(sample, extra, view, params):
    """Count a step in ``extra`` and, every ``period`` steps, call the sample hook on ``view()``
    (the stacked state after the step; built inside the branch only)."""
    period, hook = sample
    count = extra["steps"] + 1
    extra = jax.lax.cond(count % period == 0, lambda e: hook(e, view(), params), lambda e: e,
                         extra)
    return {**extra, "steps": count}


def make_step(scene: Scene, axis_name: str | None = None, checked: bool = True,
              pair_rule: bool = False):
    """The compiled-once step ``step(state, params) -> state`` for this scene, with its own
    rebuild decision (a ``lax.cond`` per step). The forward runner's fast path is
    :func:`make_unchecked_steps`; this step is what reverse mode and the checked re-run of a
    doubtful chunk use.

    axis_name: the vmap axis name when the step runs batched, so the batch shares one
    neighbour-rebuild decision.
    checked: freeze the state at the last good step when this step goes bad (non-finite, or a
    disk jumping more than its radius). The runner advances blocks of unchecked steps and
    re-runs a chunk with checked steps only when one of its blocks looks bad (see
    :func:`make_advance`).
    pair_rule: the pair forces carry the reverse-mode rule of :mod:`wetjax.sim.pair_adjoint` (the
    path reverse mode goes through; it has no forward mode).

    The step works on a state in the stacked, slot-major or split layout
    (:mod:`wetjax.sim.layouts`) and returns the same layout; a stacked state's mask is
    transposed twice per step, which the loops avoid by carrying it slot-major.
    """

    def step(state: SimState, params) -> SimState:
        orient = (lambda m: m) if layouts.mask_is_slot_major(state.layout) else layouts.slot_major
        predicted = scene.integrator.predict(state.derivatives, params.dt)
        nbrs, slots, old_mask, reference, rebuilt, lost, columns = _maybe_rebuild(
            scene, state, predicted[0], axis_name)
        new = _advanced(scene, state, params, predicted, columns, nbrs, slots,
                        orient(old_mask), reference, rebuilt, lost, pair_rule)
        new = new.replace(bridges=orient(new.bridges))
        # unstable: non-finite values, or a disk jumping more than its radius in one step (the
        # blow-up of a too-large dt, caught long before it overflows to inf)
        if not checked:
            return new
        derivatives = new.derivatives
        jump = jnp.sum((derivatives[0] - state.derivatives[0]) ** 2, axis=-1)
        sane = jnp.all(jump < state.radius**2)
        good = jnp.all(jnp.isfinite(derivatives)) & sane & (state.failed_step < 0)
        return _keep_if(good, new, state)

    return step


def _to_two_level(state: SimState, levels: tuple[int, int]) -> SimState:
    """A by-column loop state with its slots and mask in two levels (W, M = ``levels``), the list
    flagged where they overflow."""
    tl, over = neighbors.two_level(state.radius, state.mobile, state.neighbors.idx, state.slots,
                                   *levels)
    mask = None if state.bridges is None else neighbors.split_mask(state.bridges, tl)
    return state.replace(slots=tl, bridges=mask,
                         neighbors=neighbors.flag_two_level_overflow(state.neighbors, over))


def _from_two_level(state: SimState) -> SimState:
    """The inverse of :func:`_to_two_level` (the dense slots and the (K, N) slot-major mask)."""
    tl = state.slots
    mask = None if state.bridges is None else neighbors.join_mask(state.bridges, tl)
    return state.replace(slots=tl.dense, bridges=mask)


def enter_loop(state: SimState, levels: tuple[int, int] | None = None) -> SimState:
    """A stacked state in the fast path's loop layout (by column, and in two levels with
    ``levels``)."""
    state = layouts.to_loop(state, layouts.BY_COLUMN)
    return state if levels is None else _to_two_level(state, levels)


def leave_loop(state: SimState) -> SimState:
    """The inverse of :func:`enter_loop`."""
    if isinstance(state.slots, neighbors.TwoLevelSlots):
        state = _from_two_level(state)
    return layouts.to_stacked(state)


def make_unchecked_steps(scene: Scene, axis_name: str | None = None, sample=None,
                         levels: tuple[int, int] | None = None, in_loop_layout: bool = False):
    """``steps(state, params, n)``: n unchecked steps, the forward runner's fast path.

    ``sample`` (optional): ``(period, hook)``; the loop then also carries ``extra`` (whatever
    the hook keeps, with a step counter ``extra["steps"]``) and calls
    ``hook(extra, stacked_state, params)`` after every step whose count is a multiple of
    ``period``, inside the loop (a ``lax.cond`` on an unbatched counter): time averages sample
    the state without leaving the loop. ``steps(state, params, n, extra) -> (state, extra)``.

    Same steps as :func:`make_step` (``checked=False``), arranged so that no step carries a
    ``lax.cond``: an inner ``while_loop`` steps while no disk's next predicted position is more
    than skin/2 from the last rebuild, and an outer loop rebuilds (at those predicted positions,
    as the per-step ``cond`` would) and resumes. The next step's predicted positions are a loop
    carry (two contiguous columns), so the force evaluation gathers from buffers instead of
    recomputing the predictor per slot (docs/design.md, "The step and the integrator").

    ``levels`` (W, M): the loop carries the slots and the mask in two levels
    (:class:`~wetjax.sim.neighbors.TwoLevelSlots`, main width W, M overflow columns; the
    runner's :func:`~wetjax.sim.neighbors.choose_levels`): the same forces with fewer slots.
    ``in_loop_layout``: ``steps`` takes and returns states in the loop layout
    (:func:`enter_loop`), so that a caller running many blocks converts once, not per block
    (the conversions cost ~7 % of the step at 5060 disks with blocks of 32 steps, a one-off
    A/B).

    Not reverse-differentiable (``while_loop``); reverse mode uses :func:`make_step`. Under vmap
    with ``axis_name`` the batch shares every rebuild decision, so the loops stay unbatched.
    """
    integrator = scene.integrator
    plain = _from_two_level if levels is not None else (lambda s: s)
    rebuilt = _rebuilder(scene, levels)

    def need_rebuild(state, position):
        return _needs_rebuild(scene, state, position, axis_name)

    def steps(state: SimState, params, n: int, extra=None):
        dt = params.dt

        def next_columns(state):
            # x and y straight from the derivative columns: no (N, 2) array to slice
            columns = tuple(integrator.predicted_position(d, dt) for d in state.derivatives)
            return columns, need_rebuild(state, columns)

        start_step = state.step

        def sampled(new, k, extra):
            if sample is None:
                return extra
            return _maybe_sample(sample, extra, lambda: layouts.to_stacked(
                plain(new).replace(step=start_step + k + 1)), params)

        def one_step(carry):
            state, columns, k, _, extra = carry
            predicted = tuple(integrator.predict(d, dt) for d in state.derivatives)
            new = _advanced(scene, state, params, predicted, columns, state.neighbors,
                            state.slots, state.bridges, state.reference_position, None, None,
                            count=False)
            extra = sampled(new, k, extra)
            columns, need = next_columns(new)
            return new, columns, k + 1, need, extra

        def segment(carry):
            state, columns, k, need, extra = carry
            state = jax.lax.cond(need, rebuilt, lambda s, c: s, state, columns)
            return jax.lax.while_loop(lambda c: (c[2] < n) & ~c[3], one_step,
                                      (state, columns, k, jnp.asarray(False), extra))

        if not in_loop_layout:
            state = enter_loop(state, levels)
        columns, need = next_columns(state)
        carry = (state, columns, jnp.int32(0), need, extra)
        state, _, _, _, extra = jax.lax.while_loop(lambda c: c[2] < n, segment, carry)
        state = state.replace(step=state.step + n)
        if not in_loop_layout:
            state = leave_loop(state)
        return state if sample is None else (state, extra)

    return steps


def _rebuilder(scene: Scene, levels):
    """``rebuilt(state, columns)``: the loop-layout state with its list rebuilt at the
    predicted positions ``columns`` (counted in the books; bridges that do not fit counted
    lost), in the loop's slots (two levels where ``levels``)."""
    plain = _from_two_level if levels is not None else (lambda s: s)

    def rebuilt(state, columns):
        position = jnp.stack(columns, -1)
        nbrs, slots, mask, lost = _rebuilt_list(scene, plain(state), position)
        books = state.books._replace(rebuilds=state.books.rebuilds + 1)
        if mask is not None:
            books = books._replace(lost_bridges=books.lost_bridges + lost)
        new = state.replace(neighbors=nbrs, slots=slots, bridges=mask,
                            reference_position=position, books=books)
        return new if levels is None else _to_two_level(new, levels)

    return rebuilt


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
    moved = jnp.sum((end.position - start.position) ** 2, axis=-1)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(d))
                                for d in jax.tree_util.tree_leaves(end.derivatives)]))
    ok = finite & jnp.all(moved < start.radius**2) & (start.failed_step < 0)
    if axis_name is not None:
        ok = jax.lax.psum((~ok).astype(jnp.int32), axis_name) == 0
    return ok


def _block_length(steps: int) -> int:
    """The longest block of at most BLOCK_STEPS steps that divides ``steps`` (the
    differentiated path's scans need one static length)."""
    return max(b for b in range(1, min(steps, BLOCK_STEPS) + 1) if steps % b == 0)


def _block_lengths(steps: int) -> jax.Array:
    """Blocks of BLOCK_STEPS steps and one shorter remainder, as the traced lengths the fast
    path's while loops take: a step count such as 395 = 5 x 79 no longer runs as 79 blocks of 5
    (the per-block check and select then cost 1.3x the step at 5060 disks)."""
    full, rest = divmod(steps, BLOCK_STEPS)
    return jnp.asarray([BLOCK_STEPS] * full + ([rest] if rest else []), jnp.int32)


def make_advance(scene: Scene, axis_name: str | None = None,
                 differentiation: Differentiation | None = None, checked: bool = False,
                 sample=None, levels: tuple[int, int] | None = None):
    """``advance(state, params, steps)``: ``steps`` steps as blocks of unchecked steps; a block
    that fails :func:`block_is_sane` is rejected with a select: the state stays at the block's
    start (the last good state known) and ``failed_step`` is the block's first step. The host
    runner then re-runs its chunk with ``checked=True`` (every step checked, compiled only when
    needed), which stops at the exact bad step and keeps the last good state.

    ``differentiation`` (a :class:`~wetjax.sim.differentiation.Differentiation`; None: the host
    loop's forward fast path): the path a gradient goes through. The blocks are scans of steps
    with a per-step rebuild ``cond`` (reverse mode cannot go through the fast path's
    ``while_loop``); with its ``pair_rule`` the steps carry the rule of
    :mod:`wetjax.sim.pair_adjoint` and the Gear stack as five arrays (the split layout), without
    it every step is rematerialised (plain autodiff, forward mode possible). A pure run locates a
    failure to within ``BLOCK_STEPS`` steps (``wetjax.run`` finds the exact step). No block-level
    ``lax.cond`` either way: linearising one keeps the residuals of both branches, and compiling
    the checked re-run into every chunk costs compilation time.

    ``sample`` (forward only): ``(period, hook)`` as for :func:`make_unchecked_steps`;
    ``advance(state, params, steps, extra) -> (state, extra)``, and a rejected block rolls
    ``extra`` back with the state (its samples were of steps that did not happen).

    ``levels``: the two-level slots of the forward fast path (see :func:`make_unchecked_steps`;
    ignored by the checked and the differentiated paths, which keep the dense slots)."""
    if checked:
        return _checked_advance(scene, axis_name, sample)
    if sample is not None:
        if differentiation is not None:
            raise ValueError("sampled advance is forward only")
        return _sampled_advance(scene, axis_name, sample, levels)
    if differentiation is not None:
        return _differentiated_advance(scene, axis_name, differentiation)
    fast = make_unchecked_steps(scene, axis_name, levels=levels, in_loop_layout=True)

    def select_advance(state, params, steps):
        def one_fast_block(s, block):
            trial = fast(s, params, block)
            return _keep_if(block_is_sane(s, trial, axis_name), trial, s), None

        # the fast path converts to its loop layout once for all blocks
        state = jax.lax.scan(one_fast_block, enter_loop(state, levels), _block_lengths(steps))[0]
        return leave_loop(state)

    return select_advance


def _checked_advance(scene: Scene, axis_name, sample):
    """Every step checked (the re-run of a chunk whose block failed), sampled or not."""
    safe = make_step(scene, axis_name, checked=True)
    if sample is not None:
        def checked_sampled(state, params, steps, extra):
            def one(carry, _):
                s, e = carry
                s = safe(s, params)
                return (s, _maybe_sample(sample, e, lambda: layouts.to_stacked(s),
                                         params)), None

            state = layouts.to_loop(state, layouts.SLOT_MAJOR)
            state, extra = jax.lax.scan(one, (state, extra), None, length=steps)[0]
            return layouts.to_stacked(state), extra

        return checked_sampled

    def checked_advance(state, params, steps):
        return _scan_steps(safe, state, params, steps, layouts.SLOT_MAJOR)

    return checked_advance


def _sampled_advance(scene: Scene, axis_name, sample, levels):
    """The fast path sampling an average inside its blocks (a rejected block's samples roll
    back with its steps)."""
    sampled_steps = make_unchecked_steps(scene, axis_name, sample, levels, in_loop_layout=True)

    def sampled_advance(state, params, steps, extra):
        def one_block(carry, block):
            s, e = carry
            trial, e_trial = sampled_steps(s, params, block, e)
            good = block_is_sane(s, trial, axis_name)
            # a rejected block's samples were of steps that did not happen
            e = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), e_trial, e)
            return (_keep_if(good, trial, s), e), None

        state, extra = jax.lax.scan(one_block, (enter_loop(state, levels), extra),
                                    _block_lengths(steps))[0]
        return leave_loop(state), extra

    return sampled_advance


def _differentiated_advance(scene: Scene, axis_name, differentiation: Differentiation):
    """The path a gradient goes through: blocks of scanned steps, each block kept or rejected
    by a select."""
    pair_rule = differentiation.pair_rule
    step = make_step(scene, axis_name, checked=False, pair_rule=pair_rule)
    if not pair_rule:
        # plain autodiff keeps a dozen (K, N) intermediates per step: rematerialise each
        # step. With the pair rule a step's tape is a few (N,) arrays and the list's
        # partner slots, smaller than the step's input state that remat would store.
        step = jax.checkpoint(step)
    layout = layouts.SPLIT if pair_rule else layouts.SLOT_MAJOR

    def select_advance(state, params, steps):
        block = _block_length(steps)

        def one_block(s, _):
            trial = _scan_steps(step, s, params, block, layout)
            return _keep_if(block_is_sane(s, trial, axis_name), trial, s), None

        return jax.lax.scan(one_block, state, None, length=steps // block)[0]

    return select_advance


def _scan_steps(step, state, params, n, layout: str):
    """n steps of ``step`` on a stacked state, carried in ``layout`` (see
    :mod:`wetjax.sim.layouts`; the checked step needs the stacked derivatives)."""
    state = layouts.to_loop(state, layout)
    state = jax.lax.scan(lambda s, _: (step(s, params), None), state, None, length=n)[0]
    return layouts.to_stacked(state)


BLOCK_STEPS = 32
