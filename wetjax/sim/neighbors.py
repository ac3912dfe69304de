"""Neighbour lists from ``jax_md.partition`` (cell list, Dense format).

wetjax decides rebuilds itself (any disk moved more than skin/2 since the last rebuild), so a
batch of replicas can share one decision and the bridge mask can be remapped in the same branch.
The jax-md list is therefore built with ``dr_threshold = 0`` (its update always rebuilds) and a
cutoff of ``interaction range + skin`` passed as a numpy float64 scalar (jax-md down-casts
Python floats; a jax array would sit in the list's static data, where jax compares it by ==).
Overflow is never repaired inside jit: the runner checks ``overflowed`` after each chunk,
reallocates on the host and re-runs the chunk.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import dataclasses, partition

CAPACITY_MULTIPLIER = 1.25


@functools.cache
def neighbor_fns(boundary, cutoff: float, skin: float):
    """The jax-md ``NeighborListFns`` for a boundary, interaction cutoff and skin (cached for
    the process, never evicted: a list's static data holds the cell size of the functions that
    built it, and a rebuild by re-created functions brings another array into the same static
    slot, which jax can only compare inside a trace by failing; a bounded cache evicted them
    once a process had seen 64 boxes)."""

    def distance(ra, rb, **unused_kwargs):
        # A metric, not a displacement: jax-md then squares it instead of summing the squared
        # components with ``jnp.sum(dR**2, -1)``, which XLA's CPU backend hands to a slow
        # library (YNN) reduction over the size-2 axis (docs/performance.md, "Measurements
        # behind the step").
        if ra.shape[-1] != 2:  # jax-md probes dimensions 1..3; wetjax is 2-D
            raise TypeError("wetjax boundaries are two-dimensional")
        dx, dy = boundary.displacement_xy(ra[..., 0] - rb[..., 0], ra[..., 1] - rb[..., 1])
        return jnp.sqrt(dx * dx + dy * dy)

    return partition.neighbor_list(
        distance,
        jnp.asarray(boundary.cell_box, dtype=jnp.float64),
        # a numpy float64 scalar, not a jax array: jax-md keeps it as the list's cell size in
        # the pytree's static data, where jax compares it by == (inside traces too, where two
        # jax arrays compare to a tracer and fail: "checking equality of metadata fields")
        r_cutoff=np.float64(cutoff + skin),
        dr_threshold=0.0,
        capacity_multiplier=CAPACITY_MULTIPLIER,
        format=partition.NeighborListFormat.Dense,
        # without a cell list (a box under three cells wide) jax-md's candidates are int64
        # under x64 and are scattered into its int32 list, which JAX warns will become an
        # error; int32 candidates make both paths agree (a no-op on the cell-list path)
        custom_mask_function=_int32_candidates,
    )


def _int32_candidates(idx):
    return idx.astype(jnp.int32)


_CELL_LIST_FNS: dict = {}


def allocate(boundary, cutoff: float, skin: float, position, extra_capacity: int = 0):
    """Allocate a list on the host for one configuration: jax-md's allocation, same capacities,
    same list, from two compiled programs (:func:`_compiled_allocation`).

    jax-md's own ``allocate`` runs its cell list op by op, and each op compiles once per array
    shape: 1.5-2.7 s for every new number of disks (40-300 disks at -O0, 2026-12-24), against
    0.7 s here (the rebuild compiles again for each new cell capacity). Boxes under three cells
    wide (no cell list) still use jax-md's."""
    allocation = (_compiled_allocation(boundary, cutoff, skin)
                  or functools.partial(_jax_md_allocate, boundary, cutoff, skin))
    cells = boundary.cell_positions(jnp.asarray(position))
    nbrs = allocation(cells, extra_capacity)
    if nbrs.idx.shape[1] == 0:
        # a dilute gas with no pair inside the cutoff: one slot, so that the step has a shape
        # to work on (and a later approach overflows it and is repaired like any other)
        nbrs = allocation(cells, extra_capacity + 1)
    return nbrs


def _jax_md_allocate(boundary, cutoff: float, skin: float, cells, extra_capacity: int):
    """jax-md's ``allocate``, with the first allocation's cell-list functions reused: jax-md
    builds new cell-list closures at every allocation, and they are part of the list's static
    pytree data, so every new state would recompile every compiled chunk (seconds per replica of
    a sweep). They only depend on the box, the cell size and the capacity multiplier, all fixed
    by (boundary, cutoff, skin)."""
    nbrs = neighbor_fns(boundary, cutoff, skin).allocate(cells, extra_capacity=extra_capacity)
    if nbrs.cell_list_fn is None:
        return nbrs
    cell_fn, cell_size = _CELL_LIST_FNS.setdefault(
        (boundary, float(cutoff), float(skin)), (nbrs.cell_list_fn, nbrs.cell_size))
    return dataclasses.replace(nbrs, cell_list_fn=cell_fn, cell_size=cell_size)


@functools.cache
def _compiled_allocation(boundary, cutoff: float, skin: float):
    """``allocation(cells, extra_capacity)``: jax-md's Dense cell-list
    allocation as (1) the largest cell filling, compiled, from which the host takes jax-md's cell
    capacity, (2) jax-md's own rebuild at that cell capacity and the widest list (every other
    disk), compiled, from which the host takes jax-md's list capacity and cuts the list to it.
    The kept slots are the rebuilt list's first ones: the rebuild packs each disk's neighbours to
    the front in the order jax-md's allocation does (tests/test_neighbors.py compares every leaf
    and the static data). None where jax-md would use no cell list (a box under three cells)."""
    fns = neighbor_fns(boundary, cutoff, skin)
    box = jnp.asarray(boundary.cell_box, dtype=jnp.float64).astype(jnp.float32)  # as jax-md's
    cell_size = np.float64(cutoff + skin)  # jax-md's cutoff: r_cutoff + dr_threshold (0)
    if not bool(jnp.all(cell_size < box / 3.0)):  # jax-md's test for a cell list, its dtypes
        return None
    cell_fns, cell_size = _CELL_LIST_FNS.setdefault(
        (boundary, float(cutoff), float(skin)),
        (partition.cell_list(box, cell_size, CAPACITY_MULTIPLIER), cell_size))
    # the box and cell size as jax-md's cell_list hands them to its capacity estimate: the box
    # as a (1, 2) numpy array, and not the minimum cell size but the size of the cells that fill
    # the box, which the estimate floors again (often one cell fewer per side than are filled)
    filling_box = np.reshape(np.array(box), (1, -1))
    filled_cell_size = partition._cell_dimensions(2, filling_box, np.array(cell_size))[1]

    @jax.jit
    def largest_filling(cells):
        return jnp.max(partition.count_cell_filling(cells, filling_box, filled_cell_size))

    @jax.jit
    def widest(cells, template):
        nbrs = fns.update(cells, template)
        return nbrs, jnp.max(jnp.sum(nbrs.idx < cells.shape[0], axis=1))

    def allocation(cells, extra_capacity):
        n = cells.shape[0]
        # jax-md's _estimate_cell_capacity, then its neighbour capacity from the occupancy
        cell_capacity = int(int(largest_filling(cells)) * CAPACITY_MULTIPLIER) + extra_capacity
        template = partition.NeighborList(
            jnp.zeros((n, 0), jnp.int32), cells,
            partition.PartitionError(jnp.zeros((), jnp.uint8)), cell_capacity, max(n - 1, 0),
            partition.NeighborListFormat.Dense, cell_size, cell_fns, fns.update)
        nbrs, occupancy = widest(cells, template)
        # jax-md counts its prune's kept candidates; the rebuilt list holds exactly those
        capacity = int(int(occupancy) * CAPACITY_MULTIPLIER + extra_capacity)
        capacity = min(capacity, 3 ** 2 * cell_capacity, n - 1)  # jax-md's two caps
        return dataclasses.replace(nbrs, idx=jnp.asarray(np.asarray(nbrs.idx)[:, :capacity]),
                                   max_occupancy=capacity)

    return allocation


def rebuild(boundary, cutoff: float, skin: float, position, neighbors):
    """Rebuild at the list's fixed capacity (traceable)."""
    fns = neighbor_fns(boundary, cutoff, skin)
    return fns.update(boundary.cell_positions(position), neighbors)


LIST_OVERFLOW = 1 | 2
"""jax-md's overflow bits of the list's error code (neighbour list, cell list)."""

TWO_LEVEL_OVERFLOW = 64
"""A bit of the list's error code (free in jax-md's ``PartitionErrorCode``) set when more disks
had more than W neighbours than a :class:`TwoLevelSlots` has overflow columns (or one had more
than 2 W): the runner then reallocates and chooses the levels again, like any overflow."""


def overflowed(neighbors) -> jax.Array:
    """True where the list (or its cell list, or the fast path's two-level slots) ran out of
    capacity; jax-md's error code is a sticky uint8 bitmask, so this stays set until the list is
    reallocated."""
    return (neighbors.error.code & (LIST_OVERFLOW | TWO_LEVEL_OVERFLOW)) != 0


def only_two_level_overflowed(neighbors) -> bool:
    """Whether the two-level slots overflowed and the list itself did not (host)."""
    code = np.asarray(neighbors.error.code)
    return bool(np.all((code & LIST_OVERFLOW) == 0) and np.any(code & TWO_LEVEL_OVERFLOW))


@functools.cache
def _batched_rebuild(boundary, cutoff: float, skin: float):
    return jax.jit(jax.vmap(lambda p, t: rebuild(boundary, cutoff, skin, p, t), in_axes=(0, None)))


def allocate_common(boundary, cutoff: float, skin: float, positions, extra_capacity: int = 0):
    """Allocate one list per configuration with one common capacity.

    ``positions`` is (B, N, 2). A template is allocated on the host from the first configuration,
    then every configuration is rebuilt at that capacity (one compiled, vmapped call); the extra
    capacity grows until none overflows. Returns (stacked lists, extra capacity used).
    """
    positions = jnp.asarray(positions)
    extra = int(extra_capacity)
    for _ in range(16):
        template = allocate(boundary, cutoff, skin, positions[0], extra_capacity=extra)
        if positions.shape[0] == 1:  # one configuration: its own allocation cannot overflow
            return jax.tree_util.tree_map(lambda x: x[None], template), extra
        lists = _batched_rebuild(boundary, cutoff, skin)(positions, template)
        if not bool(jnp.any(overflowed(lists))):
            return lists, extra
        extra = 2 * extra + 4
    raise RuntimeError("could not allocate a common neighbour list capacity")


def moved_beyond(boundary, position, reference, distance) -> jax.Array:
    """Whether any disk moved more than ``distance`` from its reference position.
    ``position``: (N, 2) or a pair of columns (x, y).

    Written as a boolean ``any`` over x and y columns rather than ``max(sum(d^2, -1))``: XLA's
    CPU backend hands float max and sum reductions to a slow library (YNN) kernel, while the
    boolean reduction is an ordinary loop (docs/performance.md, "Measurements behind the
    step")."""
    x, y = position if isinstance(position, tuple) else (position[:, 0], position[:, 1])
    dx, dy = boundary.displacement_xy(x - reference[:, 0], y - reference[:, 1])
    return jnp.any(dx * dx + dy * dy > distance * distance)


def gather(values: jax.Array, index: jax.Array) -> jax.Array:
    """``values[index]`` for indices known to be in range: no negative-index wrap, no clamp."""
    return values.at[index].get(mode="promise_in_bounds")


@jax.custom_jvp
def slot_sum(a: jax.Array) -> jax.Array:
    """Sum over a disk's slots (axis 0 of a slot-major (K, N) array) as K - 1 adds of contiguous
    rows: one elementwise fusion, vectorised over the disks.

    Its tangent is a plain ``jnp.sum``, whose transpose (reverse mode) is one broadcast: the
    transpose of the unrolled adds was K pads per call, small fusions that took ~20 % of a
    gradient's time."""
    if a.shape[0] > 32:
        return jnp.sum(a, axis=0)
    out = a[0]
    for k in range(1, a.shape[0]):
        out = out + a[k]
    return out


@slot_sum.defjvp
def _slot_sum_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    return slot_sum(a), jnp.sum(da, axis=0)


def slot_differences(boundary, x, y, partner):
    """Minimum-image components of r_i - r_j for every slot of the slot-major ``partner``
    (K, N), from the (N,) columns x and y."""
    return boundary.displacement_xy(x[None, :] - gather(x, partner),
                                    y[None, :] - gather(y, partner))


def slot_distance(dx, dy):
    """Centre distance of every slot. The smallest normal number keeps r > 0 (and every 1/r
    finite) even in an empty slot whose partner sits on the disk itself; it changes no real
    distance. The force then needs no per-step mask beyond the precomputed
    pairability: an intermediate used by several consumers is a buffer of its own (one more
    pass over the slots)."""
    return jnp.sqrt(dx * dx + dy * dy + jnp.finfo(dx.dtype).tiny)


class Slots(NamedTuple):
    """Per-slot constants of a Dense neighbour list, fixed between rebuilds, in *slot-major*
    layout: (K, N), row k holding every disk's k-th slot (the transpose of ``idx``).

    partner: the partner's index (uint32; in empty slots disk 0, or disk 1 in disk 0's own, so
    that no slot pairs a disk with itself; gathers need no clamp and no negative-index wrap);
    pairable: a real slot whose pair can act (at least one disk mobile);
    contact: Ri + Rj; reduced_radius: Ri Rj / (Ri + Rj) (the stiffness prefactor of section 1.2.2).

    Why: computing these once per rebuild leaves two gathers per slot and step (x and y of the
    partner) where there were five; and in slot-major layout the sum over a disk's slots adds
    K contiguous rows, which XLA's CPU backend vectorises over disks, where the (N, K) layout
    made it a strided walk over 8-10 slots (docs/performance.md, "Measurements behind the
    step")."""

    partner: jax.Array
    pairable: jax.Array
    contact: jax.Array
    reduced_radius: jax.Array


def slots(radius, mobile, idx, owner=None) -> Slots:
    """The :class:`Slots` of list ``idx`` (N, K) for these radii and mobility (any leading batch
    axes; the result is (..., K, N)). ``owner``: the disk of each row of ``idx`` where the rows
    are not the disks themselves (the overflow columns of :class:`TwoLevelSlots`)."""
    radius, mobile, idx = jnp.asarray(radius), jnp.asarray(mobile), jnp.asarray(idx)
    if idx.ndim > 2:
        return jax.vmap(slots)(radius, mobile, idx)
    n = radius.shape[0]
    own = jnp.arange(idx.shape[0]) if owner is None else owner
    idx = idx.T
    valid = idx < n
    # empty slots point at disk 0, and disk 0's own at disk 1: a slot whose partner is its own
    # disk has r = 0, where the second derivative of the distance is inf and 0 * inf = NaN in
    # the initial Gear derivatives (forward mode of second order), which zeroed disk 0's third
    # and fourth derivatives at t = 0
    empty = jnp.where(own == 0, min(1, n - 1), 0)
    j = jnp.where(valid, idx, empty[None, :]).astype(jnp.uint32)
    contact, reduced_radius = pair_constants(radius, j, owner)
    mobile_i = mobile if owner is None else gather(mobile, owner)
    pairable = valid & (mobile_i[None, :] | gather(mobile, j))
    return Slots(j, pairable, contact, reduced_radius)


def pair_constants(radius, partner, owner=None):
    """(contact distance Ri + Rj, reduced radius Ri Rj / (Ri + Rj)) of every slot of the
    slot-major ``partner`` (K, N): the float fields of :class:`Slots`, bit for bit. ``owner``:
    as for :func:`slots`."""
    ri = (radius if owner is None else gather(radius, owner))[None, :]
    rj = gather(radius, partner)
    contact = ri + rj
    return contact, ri * rj / contact


class TwoLevelSlots(NamedTuple):
    """The slots of a Dense list in two levels, for the forward fast path: every disk's first W
    slots in a main block (W, N), and one more column of W slots (its slots W .. 2W - 1) for each
    disk with more than W neighbours, in an overflow block (W, M). The list's width K is 1.25x
    the largest occupancy, while most disks have about the mean: with W near the mean the two
    blocks hold 0.67-0.92x the slots of the (K, N) block
    (benchmarks/results/slot_layout_probe.json).

    main, overflow: :class:`Slots` of the two blocks (empty overflow columns point at disk 0, or 1
    for disk 0's own, like empty slots); owner: (M,) the disk of each overflow column (0 where
    unused); fold: (N,) each disk's overflow column, M for none; dense: the (K, N) slots of the
    same list (what the stacked state carries).

    A disk's force is its main block's slot sum continued over its overflow column, in slot
    order: the same additions as the (K, N) sum (the empty slots' zeros aside), so the two layouts
    give the same forces bit for bit."""

    main: Slots
    overflow: Slots
    owner: jax.Array
    fold: jax.Array
    dense: Slots


TWO_LEVEL_MIN_DISKS = 2000
"""Below this many disks the fast path keeps the dense slots: the overflow block's own kernels
cost more than its saving (N = 506: 1.05x the dense step's time with 0.88x its slots, a one-off
A/B; 5060: 0.84-0.86x, benchmarks/results/two_level_ab.json)."""


def _occupancies(idx) -> tuple[int, int, np.ndarray]:
    """(N, K, partners per disk (B, N)) of a host list ((N, K) or (B, N, K))."""
    idx = np.asarray(idx)
    idx = idx.reshape((-1, *idx.shape[-2:]))
    n, k = idx.shape[-2:]
    return n, k, (idx < n).sum(-1)


def choose_levels(idx, headroom: float = 1.5,
                  min_disks: int = TWO_LEVEL_MIN_DISKS) -> tuple[int, int] | None:
    """(W, M) for the two-level slots of the (host) list ``idx`` ((N, K) or (B, N, K), empty
    slots holding N): the main width W (at least K / 2, so that one overflow column holds the rest
    of any disk) with the fewest slots W (N + M), where M is ``headroom`` times the most disks
    over W neighbours in any replica, plus 16. None (the dense slots) where that saves less than
    a tenth of the K N slots or there are fewer than ``min_disks`` disks."""
    n, k, count = _occupancies(idx)
    if k < 2 or n < min_disks:
        return None
    best = None
    for w in range((k + 1) // 2, k):
        if count.max() > 2 * w:
            continue
        m = min(n, int(math.ceil(headroom * (count > w).sum(-1).max())) + 16)
        if best is None or w * (n + m) < best[0]:
            best = (w * (n + m), w, m)
    if best is None or best[0] > 0.9 * k * n:
        return None
    return best[1], best[2]


def levels_fit(idx, width: int, columns: int, spare: float = 0.2) -> bool:
    """Whether the host list ``idx`` fits two-level slots (``width``, ``columns``) with a fraction
    ``spare`` of the columns unused."""
    _, _, count = _occupancies(idx)
    return bool(count.max() <= 2 * width
                and (count > width).sum(-1).max() <= (1.0 - spare) * columns)


def two_level(radius, mobile, idx, dense: Slots, width: int, columns: int
              ) -> tuple[TwoLevelSlots, jax.Array]:
    """The :class:`TwoLevelSlots` (W = ``width``, M = ``columns``) of list ``idx`` (N, K; jax-md
    holds each row's neighbours first), and whether they overflowed (traceable; at every
    rebuild of the fast path)."""
    n, k = idx.shape
    count = jnp.sum(idx < n, axis=1, dtype=jnp.int32)
    over = count > width
    rank = jnp.cumsum(over.astype(jnp.int32)) - 1
    overflowed_ = (jnp.sum(over, dtype=jnp.int32) > columns) | jnp.any(count > 2 * width)
    slot_of = jnp.where(over, rank, columns)  # columns: out of range, dropped
    owner = jnp.zeros(columns, jnp.int32).at[slot_of].set(jnp.arange(n, dtype=jnp.int32),
                                                          mode="drop")
    used = jnp.arange(columns) < jnp.sum(over, dtype=jnp.int32)
    rest = idx[:, width:2 * width]
    if rest.shape[1] < width:
        rest = jnp.concatenate([rest, jnp.full((n, width - rest.shape[1]), n, idx.dtype)], 1)
    tail = jnp.where(used[:, None], rest[owner], n)  # (M, W)
    main = Slots(*(a[:width] for a in dense))  # the dense slots' first W rows
    overflow = slots(radius, mobile, tail, owner)
    fold = jnp.minimum(slot_of, columns).astype(jnp.int32)
    return TwoLevelSlots(main, overflow, owner.astype(jnp.uint32), fold, dense), overflowed_


def split_mask(mask, levels: TwoLevelSlots):
    """A slot-major (K, N) bridge mask as the (main (W, N), overflow (W, M)) pair of
    :class:`TwoLevelSlots`."""
    width, columns = levels.overflow.partner.shape
    k, n = mask.shape
    rest = mask[width:2 * width]
    if rest.shape[0] < width:
        rest = jnp.concatenate([rest, jnp.zeros((width - rest.shape[0], n), bool)])
    tail = gather(rest.T, levels.owner).T & levels.overflow.pairable
    return mask[:width], tail


def join_mask(masks, levels: TwoLevelSlots):
    """The inverse of :func:`split_mask`: the slot-major (K, N) mask of the dense slots."""
    main, tail = masks
    width, n = main.shape
    k = levels.dense.partner.shape[0]
    padded = jnp.concatenate([tail, jnp.zeros((width, 1), bool)], 1)  # column M: none
    rest = gather(padded.T, levels.fold).T  # (W, N)
    full = jnp.concatenate([main, rest])
    if full.shape[0] < k:
        full = jnp.concatenate([full, jnp.zeros((k - full.shape[0], n), bool)])
    return full[:k]


def flag_two_level_overflow(nbrs, overflowed_):
    """The list with :data:`TWO_LEVEL_OVERFLOW` set where ``overflowed_``."""
    return dataclasses.replace(nbrs, error=nbrs.error.update(TWO_LEVEL_OVERFLOW, overflowed_))


def continued_slot_sum(start: jax.Array, a: jax.Array) -> jax.Array:
    """``start`` plus the rows of the slot-major ``a`` added in order: a sum over slots that
    continues one begun elsewhere (a disk's overflow column after its main block)."""
    out = start
    for k in range(a.shape[0]):
        out = out + a[k]
    return out
