"""Layouts of the state: how its Gear derivatives and bridge mask are arranged in memory.

Users only ever see :data:`STACKED`. The compiled loops carry the state in another layout and
convert back when they return (:func:`to_loop`, :func:`to_stacked`); ``SimState.layout`` (a static
field) says which one a state is in, so ``state.position`` and ``state.velocity`` work in all.
Why the loops rearrange at all is measured in docs/performance.md ("Loop layouts").

========== ============================================== ========================
layout     derivatives                                    bridge mask
========== ============================================== ========================
stacked    one (k, N, 2) array: r, v, a[, b, c]           (N, K), aligned with idx
slot_major one (k, N, 2) array (the checked step)         (K, N), like the slots
split      a tuple of the k (N, 2) arrays (reverse mode)  (K, N)
by_column  ((x_0 .. x_k-1), (y_0 .. y_k-1)) of (N,) arrays (K, N)
           (the forward fast path)
========== ============================================== ========================
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

STACKED = "stacked"
SLOT_MAJOR = "slot_major"
SPLIT = "split"
BY_COLUMN = "by_column"
LAYOUTS = (STACKED, SLOT_MAJOR, SPLIT, BY_COLUMN)


def slot_major(mask):
    """A bridge mask in the (N, K) layout as the step's slot-major (K, N), and back (the
    transpose is its own inverse). None stays None."""
    return None if mask is None else mask.T


def mask_is_slot_major(layout: str) -> bool:
    return layout != STACKED


def derivative(derivatives, layout: str, order: int) -> jax.Array:
    """The ``order``-th time derivative (0: position) as an ([batch,] N, 2) array."""
    if layout == BY_COLUMN:
        return jnp.stack([derivatives[0][order], derivatives[1][order]], -1)
    if layout == SPLIT:
        return derivatives[order]
    return derivatives[..., order, :, :]


def to_loop(state, layout: str):
    """``state`` (stacked) in ``layout``."""
    if layout == STACKED:
        return state
    state = state.replace(bridges=slot_major(state.bridges), layout=layout)
    if layout == BY_COLUMN:
        return state.replace(derivatives=tuple(tuple(d[:, c] for d in state.derivatives)
                                               for c in (0, 1)))
    if layout == SPLIT:
        return state.replace(derivatives=tuple(state.derivatives))
    return state


def to_stacked(state):
    """The inverse of :func:`to_loop`."""
    if state.layout == STACKED:
        return state
    derivatives = state.derivatives
    if state.layout == BY_COLUMN:
        derivatives = jnp.stack([jnp.stack(parts, -1) for parts in zip(*derivatives, strict=True)])
    elif state.layout == SPLIT:
        derivatives = jnp.stack(derivatives)
    return state.replace(derivatives=derivatives, bridges=slot_major(state.bridges),
                         layout=STACKED)
