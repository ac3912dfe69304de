"""Compiled chunks of steps: ``jit(lax.scan)`` over a chunk with records and time averages, the
chunk energies, and :func:`simulate`, the same dynamics as one pure function for ``jax.grad``
and ``jax.vmap`` (chunks rematerialised with ``jax.checkpoint``, so reverse mode stores one state
per record instead of one per step)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import (
    InvalidInputError,
    LostBridgeError,
    UnstableRunError,
)
from ..model.parameters import Params
from ..model.scene import Scene
from . import advance, averaging, compile_budget, evaluate, neighbors, observables, sharding
from .averaging import Average
from .differentiation import REVERSE, Differentiation
from .initial import BATCH_AXIS
from .recording import NOTHING, Record, observe
from .state import SimState

# host values of state arrays: a plain np.asarray, or a gather when the batch is split over
# several processes (wetjax.parallel.distributed)
_host = sharding.to_host


def _chunk_fn(scene: Scene, record: Record, n_records: int, every: int, axis_name,
              differentiation: Differentiation | None, checked: bool = False, levels=None):
    """``chunk(state, params)``: ``n_records`` record intervals of ``every`` steps; the host
    loop's fast path (``differentiation`` None) or the path a gradient goes through, each
    interval rematerialised."""
    advance_fn = advance.make_advance(scene, axis_name=axis_name,
                                      differentiation=differentiation, checked=checked,
                                      levels=levels)

    def interval(state, params):
        state = advance_fn(state, params, every)
        return state, observe(scene, record, state, params)

    if differentiation is not None:
        interval = jax.checkpoint(interval)

    def chunk(state, params):
        return jax.lax.scan(lambda s, _: interval(s, params), state, None, length=n_records)

    return chunk


def _averaged_chunk_fn(scene: Scene, record: Record, average: Average, n_records: int,
                       every: int, n_slots: int, axis_name, checked: bool = False, levels=None):
    """A chunk of ``n_records`` record intervals of ``every`` steps that also samples
    ``average`` every ``average.sample_every`` steps into per-block sums, inside the steps'
    own loop (:func:`wetjax.sim.advance.make_unchecked_steps`' sample hook: the blocks keep
    their length, and a rejected block rolls its samples back with its steps).

    ``chunk(state, params, ring, done, first_block) -> (state, records, sums, ring)``: ``done``
    samples were taken before this chunk, ``first_block`` is the block of its first sample; both
    are traced (no recompilation per chunk) and shared by a batch, so the block slot a sample
    goes to is one dynamic index for all replicas."""
    spb = average.samples_per_block

    def chunk(state, params, ring, done, first_block):
        acc, layout = averaging.empty_accumulators(scene, average, state, params, n_slots, ring)
        sampler = averaging.make_sampler(scene, average, layout)

        def hook(extra, view, params):
            slot = (done + extra["samples"]) // spb - first_block  # sample done + samples + 1
            acc, ring = sampler(extra["acc"], extra["ring"], view, params, extra["clock"], slot)
            return {**extra, "acc": acc, "ring": ring, "clock": averaging.clock_of(view),
                    "samples": extra["samples"] + 1}

        advance_fn = advance.make_advance(scene, axis_name=axis_name, checked=checked,
                                          sample=(average.sample_every, hook), levels=levels)
        extra = {"acc": acc, "ring": ring, "clock": averaging.clock_of(state),
                 "samples": jnp.int32(0), "steps": jnp.int32(0)}

        def interval(carry, _):
            state, extra = advance_fn(*carry[:1], params, every, carry[1])
            return (state, extra), observe(scene, record, state, params)

        (state, extra), recs = jax.lax.scan(interval, (state, extra), None, length=n_records)
        return state, recs, layout.unflatten(extra["acc"]), extra["ring"]

    return chunk


def _energies(scene: Scene, state: SimState, params):
    """(kinetic energy, potential energy, the sum of the potential's terms' sizes) of a state:
    what the energy-growth check compares."""
    evaluation = evaluate.evaluate_state(scene, state, params)
    return (observables.kinetic_energy(scene, state, params), evaluation.potential_energy,
            evaluation.potential_energy_size)


def _with_energies(scene: Scene, chunk):
    """``chunk`` that also returns the energies at its start and end (two force evaluations per
    chunk, inside the compiled program: no compilation of their own)."""
    def measured(state, params, *args):
        start = _energies(scene, state, params)
        out = chunk(state, params, *args)
        return (*out, (start, _energies(scene, out[0], params)))

    return measured


@functools.lru_cache(maxsize=64)
def _compiled_averaged_chunk(scene: Scene, record: Record, average: Average, n_records: int,
                             every: int, n_slots: int, param_axes, checked: bool = False,
                             levels=None):
    if param_axes is None:
        return jax.jit(_with_energies(scene, _averaged_chunk_fn(
            scene, record, average, n_records, every, n_slots, None, checked, levels)))
    chunk = _with_energies(scene, _averaged_chunk_fn(scene, record, average, n_records, every,
                                                     n_slots, BATCH_AXIS, checked, levels))
    return jax.jit(jax.vmap(chunk, in_axes=(0, param_axes, 0, None, None),
                            axis_name=BATCH_AXIS))


@functools.lru_cache(maxsize=128)
def _compiled_chunk(scene: Scene, record: Record, n_records: int, every: int, param_axes,
                    checked: bool = False, levels=None):
    """The jitted chunk; ``checked``: every step checked (the re-run of a chunk in which a block
    failed its sanity check, compiled only then); ``levels``: the fast path's two-level slots
    (:func:`wetjax.sim.neighbors.choose_levels`)."""
    if param_axes is None:
        return jax.jit(_with_energies(scene, _chunk_fn(scene, record, n_records, every, None,
                                                       None, checked, levels=levels)))
    chunk = _with_energies(scene, _chunk_fn(scene, record, n_records, every, BATCH_AXIS, None,
                                            checked, levels=levels))
    return jax.jit(jax.vmap(chunk, in_axes=(0, param_axes), axis_name=BATCH_AXIS))


compile_budget.register_cache(_compiled_averaged_chunk.cache_clear)
compile_budget.register_cache(_compiled_chunk.cache_clear)


def checked_record(scene: Scene, record) -> Record:
    """``record`` checked against the scene (None: record nothing but time and step)."""
    if record is None:
        return NOTHING
    if not isinstance(record, Record):
        raise InvalidInputError(f"record must be a wetjax.Record, got {type(record).__name__}")
    record.check(scene)
    return record


def simulate(
    scene: Scene,
    state: SimState,
    params: Params,
    steps: int,
    record: Record | None = None,
    *,
    axis_name: str | None = None,
    differentiation: Differentiation = REVERSE,
):
    """Pure, differentiable run of ``steps`` steps recording ``record`` every ``record.every``
    steps (once at the end if ``record.every`` is None).

    Returns (final state, records with a leading time axis). No overflow repair is possible
    here: allocate enough capacity up front and check ``check_run(state)`` afterwards; a run that
    went unstable keeps the state at the start of the block of steps (at most
    ``advance.BLOCK_STEPS``) in which it did, and reports that block's first step. Each record
    interval and each step is rematerialised in reverse mode, bounding memory by one state per
    record.
    Use ``axis_name`` when calling under ``jax.vmap(..., axis_name=...)`` to share rebuilds.

    ``differentiation`` (:mod:`wetjax.sim.differentiation`): ``wetjax.REVERSE`` (default)
    uses the hand-written reverse rule of the pair forces (:mod:`wetjax.sim.pair_adjoint`:
    Newton's third law turns the transposed gathers into gathers, nothing per slot is stored)
    and carries the Gear stack as five arrays; same values, faster gradients
    (benchmarks/gradient_cost.py). That rule has no forward mode: pass ``wetjax.FORWARD`` for
    ``jax.jvp``/``jax.jacfwd`` through a run (plain autodiff everywhere).
    """
    record = checked_record(scene, record)
    every = record.every or steps
    if steps % every:
        raise InvalidInputError("steps must be a multiple of record.every")
    if not isinstance(differentiation, Differentiation):
        raise InvalidInputError("simulate: differentiation must be wetjax.REVERSE, "
                                f"wetjax.FORWARD or a Differentiation, got {differentiation!r}")
    chunk = _chunk_fn(scene, record, steps // every, every, axis_name, differentiation)
    return chunk(state, params)


def check_run(state: SimState) -> None:
    """Raise if a (pure) run overflowed its neighbour list, lost a bridge or went unstable."""
    if bool(jnp.any(neighbors.overflowed(state.neighbors))):
        raise RuntimeError(
            "the neighbour list overflowed during the run: allocate more capacity "
            "(extra_capacity) or use wetjax.run, which repairs overflow"
        )
    if bool(jnp.any(state.books.lost_bridges > 0)):
        raise LostBridgeError("a bridged pair left the neighbour list before it ruptured")
    failed = _host(state.failed_step)
    if np.any(failed >= 0):
        raise UnstableRunError(int(failed[failed >= 0].min()), float(np.max(_host(state.time))),
                               state)
