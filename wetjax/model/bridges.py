"""Capillary bridges as a boolean pair mask (section 1.2.3).

The mask has the shape of the Dense neighbour list, ``(N, K)``: ``mask[i, k]`` says whether disk i
is bridged to disk ``idx[i, k]``. Both directions of a pair are stored and updated from the same
(symmetric) geometry, so they always agree. A neighbour rebuild reorders the slots; ``remap``
carries each bridge to its new slot. Inside the step the mask is used transposed, slot-major
(K, N), like the other per-slot arrays (``wetjax.sim.layouts.slot_major``).
"""

from __future__ import annotations

import jax.numpy as jnp


def update_mask(old_mask, separation, active, rupture_limit):
    """The hysteresis rule: a bridge forms on contact (s <= 0), persists while s <= the rupture
    limit, and does not re-form before the next contact."""
    return active & (old_mask | (separation <= 0.0)) & (separation <= rupture_limit)


def remap(old_idx, old_mask, new_idx):
    """Carry bridges from the slots of ``old_idx`` to those of ``new_idx`` (any capacities).

    Cost O(N K_old K_new): linear in N, done only on rebuilds.
    """
    n = old_idx.shape[0]
    same = new_idx[:, :, None] == old_idx[:, None, :]
    carried = jnp.any(same & old_mask[:, None, :], axis=-1)
    return carried & (new_idx < n)


def count(mask):
    """Number of bridges (each stored twice)."""
    return jnp.sum(mask) // 2


def to_immobile(mask, idx, mobile):
    """Bridges between a mobile and an immobilized disk (a floor's bridges), each counted once;
    ``mask`` and ``idx`` (..., N, K), ``mobile`` (..., N): a batch gives one count per replica.
    Padding slots (``idx == N``) count as immobile partners and carry no bridge."""
    n = mobile.shape[-1]
    padded = jnp.concatenate([mobile, jnp.zeros(mobile.shape[:-1] + (1,), bool)], axis=-1)
    flat = idx.reshape(idx.shape[:-2] + (-1,))
    partner_mobile = jnp.take_along_axis(padded, flat, axis=-1).reshape(idx.shape)
    return jnp.sum(mask & (idx < n) & mobile[..., None] & ~partner_mobile, axis=(-2, -1))


def per_disk(mask):
    """Bridges per disk."""
    return jnp.sum(mask, axis=1)
