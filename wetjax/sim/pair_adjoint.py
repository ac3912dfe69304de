"""Reverse mode of the pair-force sums from Newton's third law: no scatter, no stored tape.

The force on disk i from its Dense neighbour slots is ``F_i = sum_k c_ik d_ik`` with
``d_ik = r_i - r_j`` (minimum image) and a per-slot coefficient ``c_ik`` (magnitude / distance)
that is *even* under the swap of the pair (``c_ik = c_jk'`` for the slot k' of j that holds i):
the force law, the bridge and the normal damping depend on the pair only through r, the
overlap, the radii and ``(v_i - v_j) . e_ij``. The slot vector ``phi(d) = c d`` is then odd and
its Jacobian ``J`` even, so in a symmetric (full) list the cotangent of the positions is

    dL/dr_i = sum_k J_ik^T (g_i - g_j),      g = dL/dF,

a *gather* of the force cotangent at the partners followed by the same row sum as the forward
pass. Autodiff would transpose the forward gather ``x[j]`` into a scatter-add and keep a dozen
per-slot intermediates for every step; here the tape of a step is the positions, velocities,
partner slots and masks, and the backward pass recomputes the geometry (two gathers), the float
slot constants (from the radii) and the coefficient's derivatives (one elementwise VJP of the
scalar ``c(r, w)``, ``w = (v_i - v_j) . d_ik``). Cotangents of everything else the coefficient
depends on (parameters, the per-slot contact distance, reduced radius and radii) are returned
*symmetrised*, ``1/2 (g_i - g_j)`` in place of ``g_i``: exact for any quantity that is a function
of the pair (each pair is stored in two slots), which parameters and radii are.

Preconditions (true for every list wetjax builds, checked in tests/test_pair_adjoint.py): the
list is symmetric (jax-md Dense lists are full lists), empty slots have a zero coefficient, and
the masks (pairability, bridges) are symmetric. An overflowed list is not symmetric; such a run
is rejected anyway (``check_run``).

A ``custom_vjp`` has no forward mode: ``simulate(..., differentiation=wetjax.FORWARD)``
differentiates the same steps with plain autodiff (``jax.jvp``/``jax.jacfwd`` work there). What
the rule and the small tape buy is measured in docs/performance.md ("Where a gradient's time goes").
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

from .neighbors import gather, slot_differences, slot_distance, slot_sum


def _differences(boundary, x, y, vx, vy, partner):
    """Minimum-image position differences and velocity differences of every slot (K, N)."""
    dx, dy = slot_differences(boundary, x, y, partner)
    if vx is None:
        return dx, dy, None, None
    return dx, dy, vx[None, :] - gather(vx, partner), vy[None, :] - gather(vy, partner)


def coefficient_sums(coefs, dx, dy) -> tuple:
    """Per-disk sums ``(sum_k c dx, sum_k c dy)`` of every per-slot coefficient array in
    ``coefs``, flattened: (x of the first, y of the first, x of the second, ...). The forward
    of :func:`slot_force_sums`, and the force sums of the plain path."""
    out = []
    for c in coefs:
        out += [slot_sum(c * dx), slot_sum(c * dy)]
    return tuple(out)


def _materialised(tree):
    """The same values, as buffers of their own.

    XLA's CPU backend drops optimisation barriers before fusion and fuses cheap producers into
    every consumer: a gather recomputes its operand's producer (the adjoint of the integrator)
    per gathered element, and each row sum recomputes the whole slot chain. The branches of a
    ``cond`` are not fused across, so a ``cond`` on a predicate that is always true (but not
    known to be) materialises them (docs/performance.md)."""
    first = jax.tree_util.tree_leaves(tree)[0].reshape(-1)[0]
    always = jnp.isfinite(first) | (first != 0)  # NaN != 0 too

    def same(t):  # a distinct branch (XLA merges identical ones); never taken
        return jax.tree_util.tree_map(
            lambda a: a + 0 if jnp.issubdtype(a.dtype, jnp.inexact) else a, t)

    return jax.lax.cond(always, lambda t: t, same, tree)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2))
def slot_force_sums(coefficients: Callable, pair_constants: Callable, boundary, x, y, vx, vy,
                    partner, constants, masks, radius, params):
    """Per-disk sums ``(sum_k c dx, sum_k c dy)`` for every coefficient array ``c`` that
    ``coefficients(r, w, constants, masks, params)`` returns (a tuple), flattened into one tuple
    of (N,) arrays: (x of the first, y of the first, x of the second, ...). ``r`` is the slot's
    centre distance and ``w = (v_i - v_j) . (r_i - r_j)`` (None without velocities), so every
    coefficient is a function of the pair by construction.

    x, y: (N,) positions; vx, vy: (N,) velocities or None; partner: (K, N) uint32 slot-major
    partner indices; constants: per-slot float constants (pytree of (K, N) or (1, N) arrays,
    e.g. contact distance and reduced radius), equal to ``pair_constants(radius, partner)``,
    which the backward pass calls instead of storing them for every step; masks: per-slot
    booleans (symmetric). ``coefficients`` and ``pair_constants`` must not close over traced
    values."""
    return _primal(coefficients, boundary, x, y, vx, vy, partner, constants, masks, params)


def _primal(coefficients, boundary, x, y, vx, vy, partner, constants, masks, params):
    dx, dy, dvx, dvy = _differences(boundary, x, y, vx, vy, partner)
    w = None if dvx is None else dvx * dx + dvy * dy
    return coefficient_sums(coefficients(slot_distance(dx, dy), w, constants, masks, params),
                            dx, dy)


def _forward(coefficients, pair_constants, boundary, x, y, vx, vy, partner, constants, masks,
             radius, params):
    out = _primal(coefficients, boundary, x, y, vx, vy, partner, constants, masks, params)
    # the float slot constants are not stored: a reverse pass through a scan would keep a copy
    # per step, which costs more than recomputing them
    return out, (x, y, vx, vy, partner, masks, radius, params)


def _backward(coefficients, pair_constants, boundary, residuals, cotangents):
    """``phi = c(r, w) d`` per slot, so with the slot cotangent ``u = g_i - g_j``:
    ``dL/dd = c u + (u.d) (dc/dr d / r + dc/dw dv)`` and ``dL/ddv = (u.d) dc/dw d``; the
    derivatives of the scalar coefficient come from one elementwise VJP with cotangent u.d."""
    x, y, vx, vy, partner, masks, radius, params = residuals
    x, y, vx, vy, cotangents = _materialised((x, y, vx, vy, cotangents))
    constants = pair_constants(radius, partner)
    dx, dy, dvx, dvy = _differences(boundary, x, y, vx, vy, partner)
    r = slot_distance(dx, dy)
    w = None if dvx is None else dvx * dx + dvy * dy
    # the cotangent of slot (i, k) is g_i - g_j: Newton's third law replaces the scatter
    u = [g[None, :] - gather(g, partner) for g in cotangents]
    ux, uy = u[0::2], u[1::2]
    ud = tuple(a * dx + b * dy for a, b in zip(ux, uy, strict=True))
    coefs, pull = jax.vjp(lambda r, w, k, p: coefficients(r, w, k, masks, p), r, w, constants,
                          params)
    ct_r, ct_w, ct_constants, ct_params = pull(ud)
    radial = ct_r / r
    ct_dx = radial * dx
    ct_dy = radial * dy
    for c, a, b in zip(coefs, ux, uy, strict=True):
        ct_dx = ct_dx + c * a
        ct_dy = ct_dy + c * b
    ct_vx = ct_vy = None
    if w is not None:
        ct_dx = ct_dx + ct_w * dvx
        ct_dy = ct_dy + ct_w * dvy
    # one pass computes both slot cotangents (else each row sum recomputes the whole chain)
    ct_dx, ct_dy, ct_w, dx, dy = _materialised((ct_dx, ct_dy, ct_w, dx, dy))
    if w is not None:
        ct_vx, ct_vy = slot_sum(ct_w * dx), slot_sum(ct_w * dy)

    def half(tree):  # the symmetrised cotangent
        return jax.tree_util.tree_map(lambda a: 0.5 * a, tree)

    return (slot_sum(ct_dx), slot_sum(ct_dy), ct_vx, ct_vy, None, half(ct_constants), None,
            None, half(ct_params))


slot_force_sums.defvjp(_forward, _backward)
