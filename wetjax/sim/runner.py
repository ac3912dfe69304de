"""Runner: initial states, compiled chunks of steps, the host loop, batches and gradients.

``run`` compiles ``jit(lax.scan)`` over a chunk of steps, records the observables of a
:class:`~wetjax.sim.recording.Record` every ``Record.every`` steps on the device, and loops over
chunks on the host for progress, neighbour overflow repair (reallocate, re-run the chunk: no step
is lost), instability stops and a per-chunk hook (outputs, checkpoints). It is the one host loop:
scene-file jobs, replica workers and the yield search all run through it (``run_stages`` for
protocols of several parameter stages). ``simulate`` is the same dynamics as one pure function
(no host loop), for ``jax.grad`` and ``jax.vmap``; its chunks are rematerialised
(``jax.checkpoint``) so reverse mode stores one state per record instead of one per step.
"""

from __future__ import annotations

import functools
import math
import sys
import time as _time
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import (
    FLOW_SKIN_FRACTION,
    EnergyGrowthError,
    FlowTooFastError,
    InvalidInputError,
    LostBridgeError,
    UnstableRunError,
)
from ..model import stability
from ..model.forces import SMOOTH_CUTOFF_WIDTHS
from ..model.parameters import Params, max_value, validate_params
from ..model.particles import MAX_START_OVERLAP, Particles, validate_particles, worst_overlap
from ..model.scene import Scene
from . import advance, averaging, evaluate, layouts, neighbors, observables, sharding
from .averaging import Average, Averager, Averages
from .recording import NOTHING, Record, concat, observe, up_to
from .state import Books, SimState

# host values of state arrays: a plain np.asarray, or a gather when the batch is split over
# several processes (wetjax.parallel.distributed)
_host = sharding.to_host

DEFAULT_SKIN = 0.3  # in mean diameters; see benchmarks/ for the rebuild-rate trade-off
BATCH_AXIS = "batch"


def _dtype(scene: Scene):
    return jnp.float64 if scene.state_dtype == "float64" else jnp.float32


def _check_x64(scene: Scene):
    if scene.state_dtype == "float64" and not jax.config.read("jax_enable_x64"):
        raise InvalidInputError(
            f"this scene is {scene.dtype} (a float64 state) but JAX runs in 32-bit mode "
            "(jax_enable_x64 is off): call "
            "wetjax.enable_float64() (or set JAX_ENABLE_X64=1) before creating any JAX array, "
            "or use Scene(..., dtype='float32')"
        )


def interaction_range(
    scene: Scene, max_radius: float, params: Params, max_rupture_separation: float | None = None
) -> float:
    """Largest centre distance at which two disks still interact (the neighbour cutoff before
    the skin): the repulsion range, or contact + the largest rupture separation for bridges, so no
    bridge can leave the list before it ruptures."""
    contact = 2.0 * max_radius
    cutoff = scene.repulsion.range_factor * contact
    if scene.bridges is not None:
        reach = max_value(params.rupture_separation)
        if scene.bridges.smooth:
            reach += SMOOTH_CUTOFF_WIDTHS * max_value(params.rupture_width)
        if max_rupture_separation is not None:
            reach = max(reach, float(max_rupture_separation))
        cutoff = max(cutoff, contact + reach)
    return float(cutoff)


def validate_input(scene, particles_seq, params, skin, check_dt,
                   max_overlap: float | None = MAX_START_OVERLAP) -> None:
    """Everything about a run's input that can be checked before anything compiles: the scene,
    the parameters, the skin, every configuration against the boundary, the start overlaps
    (``max_overlap``, a fraction of the smaller radius) and the time step."""
    if not isinstance(scene, Scene):
        raise InvalidInputError(f"scene must be a wetjax.Scene, got {type(scene).__name__}")
    _check_x64(scene)
    validate_params(params)
    if not (isinstance(skin, int | float) and skin > 0 and np.isfinite(skin)):
        raise InvalidInputError(f"skin must be a finite number > 0, got {skin!r}")
    ns = {p.n for p in particles_seq}
    for p in particles_seq:
        validate_particles(p, scene.boundary)
    if len(ns) != 1:
        raise InvalidInputError(f"all replicas need the same number of disks, got {sorted(ns)}")
    if max_overlap is not None and not (isinstance(max_overlap, int | float)
                                        and max_overlap >= 0):
        raise InvalidInputError(f"max_overlap must be a number >= 0 or None, got {max_overlap!r}")
    check_overlaps(scene, particles_seq, max_overlap)
    if check_dt:
        for p in particles_seq:
            stability.check_time_step(scene, p, params)
    if scene.bridges is not None and scene.bridges.smooth:
        if np.any(np.asarray(params.rupture_width) <= 0):
            raise InvalidInputError("a smooth bridge law needs Params.rupture_width > 0")


def _cold_near_onset(g: evaluate.PairGeometry, derivatives, velocity, dt):
    """Gear's third and fourth derivatives set to zero (a cold start) for every disk with a
    contact whose overlap is smaller than the relative motion of its pair in one step.

    b = da/dt and c = d2a/dt2 come from the force law's derivatives at t = 0; near contact onset
    those grow without bound (c ~ delta^-1.5 for alpha = 0.5: ~7e9 for the 1e-16 round-off
    overlaps of the gap-0 and gap-0.2 piles), but they describe the law only over a distance
    ~delta, which the first step leaves. Extrapolated over the step they throw the disk off
    (docs/design.md, "Gear's start near contact onset"); a cold start is exact to the
    integrator's order there. ``g``: the geometry at t = 0."""
    a = derivatives[2]
    j = g.partner
    rel = []
    for field in (velocity, a):
        dx = field[:, 0][None, :] - neighbors.gather(field[:, 0], j)
        dy = field[:, 1][None, :] - neighbors.gather(field[:, 1], j)
        rel.append(jnp.sqrt(dx * dx + dy * dy))
    motion = rel[0] * dt + 0.5 * rel[1] * dt * dt  # how far the pair moves in one step
    overlap = g.contact - g.r
    near_onset = g.active & (overlap > 0.0) & (overlap < motion)
    cold = neighbors.slot_sum(near_onset.astype(jnp.int32)) > 0
    keep = ~cold[:, None]
    return derivatives.at[3].set(jnp.where(keep, derivatives[3], 0.0)).at[4].set(
        jnp.where(keep, derivatives[4], 0.0))


def _assemble(
    scene: Scene,
    cutoff: float,
    skin: float,
    position,
    velocity,
    radius,
    species,
    mobile,
    nbrs,
    params,
) -> SimState:
    """Pure part of the initialisation (vmappable): initial bridges, derivatives, books."""
    dtype = position.dtype
    mass = jnp.pi * radius * radius
    velocity = jnp.where(mobile[:, None], velocity, 0.0)
    bridges = None
    ruptures = None
    slots = neighbors.slots(radius, mobile, nbrs.idx)
    g = evaluate.pair_geometry(scene.boundary, position, radius, slots)
    if scene.bridges is not None:
        bridges = (g.active & (g.r <= g.contact)).T  # disks in contact start bridged
        ruptures = jnp.zeros(position.shape[0], jnp.int32)

    def acceleration(r, v):
        ev = evaluate.evaluate(
            scene, params, r, v, radius, mass, mobile, slots, layouts.slot_major(bridges),
            hysteresis=False
        )
        return ev.force / mass[:, None]

    derivatives = scene.integrator.initial_derivatives(acceleration, position, velocity)
    if scene.integrator.order > 3:
        derivatives = _cold_near_onset(g, derivatives, velocity, params.dt)
    state = SimState(
        derivatives=derivatives.astype(dtype),
        radius=radius,
        mass=mass,
        species=species,
        mobile=mobile,
        neighbors=nbrs,
        slots=slots,
        reference_position=position,
        bridges=bridges,
        ruptures_per_disk=ruptures,
        time=jnp.zeros((), dtype),
        step=jnp.zeros((), jnp.int64 if dtype == jnp.float64 else jnp.int32),
        books=Books.zeros(dtype),
        failed_step=jnp.full((), -1, jnp.int64 if dtype == jnp.float64 else jnp.int32),
        cutoff=cutoff,
        skin=skin,
    )
    ev = evaluate.evaluate_state(scene, state, params)
    p_inj, p_drag, p_damp = evaluate.powers(scene, ev, state.velocity, state.velocity, params)
    books = state.books._replace(power_injected=p_inj, power_drag=p_drag, power_damping=p_damp)
    return state.replace(books=books)


def check_overlaps(scene: Scene, particles_seq, limit: float | None) -> None:
    """Refuse a start in which two disks overlap by more than ``limit`` times the smaller radius
    (None: any overlap, a soft start). Host numpy (:func:`wetjax.model.particles.worst_overlap`),
    so scene-file validation makes the same check without building a list."""
    if limit is None:
        return
    for b, p in enumerate(particles_seq):
        worst = worst_overlap(scene.boundary, p.position, p.radius)
        if worst is None or worst[2] <= limit:
            continue
        i, j, overlap, dist = worst
        r = np.asarray(p.radius)
        where = f" in replica {b}" if len(particles_seq) > 1 else ""
        raise InvalidInputError(
            f"disks {i} and {j}{where} start overlapping by {overlap:.3g} of the smaller "
            f"radius (distance {dist:.4g}, radii {r[i]:.4g} and {r[j]:.4g}); more than "
            f"{limit:g} is refused (coincident disks feel no force, deep overlaps explode): "
            "move them apart, or allow it (max_overlap=None in Python, [geometry] "
            "max_overlap in a scene file)")


@functools.lru_cache(maxsize=64)
def _compiled_assemble(scene: Scene, cutoff: float, skin: float, param_axes):
    assemble = functools.partial(_assemble, scene, cutoff, skin)
    return jax.jit(jax.vmap(assemble, in_axes=(0, 0, 0, 0, 0, 0, param_axes)))


def _param_axes(params: Params):
    return Params(*(0 if np.ndim(v) == 1 else None for v in params))


def _cast_params(scene, params: Params) -> Params:
    return params.astype(_dtype(scene))


def initial_state(
    scene: Scene,
    particles: Particles,
    params: Params,
    *,
    skin: float = DEFAULT_SKIN,
    max_rupture_separation: float | None = None,
    extra_capacity: int = 0,
    check_dt: bool = True,
    max_radius: float | None = None,
    max_overlap: float | None = MAX_START_OVERLAP,
) -> SimState:
    """Validate the input and build the state at t = 0.

    Disks in contact start bridged (a wet scene). ``max_rupture_separation`` widens the neighbour
    cutoff for later stages that raise S_c; ``max_radius`` for protocols that grow the disks.
    ``check_dt=False`` skips the time-step guard (for studies that probe instability on purpose).
    ``max_overlap``: the largest overlap of two disks at the start, as a fraction of the smaller
    radius (None: any, for soft starts that push overlapping disks apart on purpose).
    """
    return initial_states(
        scene,
        [particles],
        params,
        skin=skin,
        max_rupture_separation=max_rupture_separation,
        extra_capacity=extra_capacity,
        check_dt=check_dt,
        max_radius=max_radius,
        max_overlap=max_overlap,
        _single=True,
    )


def initial_states(
    scene: Scene,
    particles: Particles | Sequence[Particles],
    params: Params,
    *,
    skin: float = DEFAULT_SKIN,
    max_rupture_separation: float | None = None,
    extra_capacity: int = 0,
    check_dt: bool = True,
    batch_size: int | None = None,
    max_radius: float | None = None,
    max_overlap: float | None = MAX_START_OVERLAP,
    _single: bool = False,
) -> SimState:
    """A batch of initial states with one common neighbour capacity.

    ``particles`` is a sequence of configurations (one per replica) or one configuration shared by
    all replicas; ``params`` may hold 1-D arrays (one value per replica). The batch size is taken
    from the sequence, the parameter arrays or ``batch_size``.
    """
    seq = [particles] if isinstance(particles, Particles) else list(particles)
    validate_input(scene, seq, params, skin, check_dt, max_overlap)
    sizes = {len(seq)} if len(seq) > 1 else set()
    if params.batch_size() is not None:
        sizes.add(params.batch_size())
    if batch_size is not None:
        sizes.add(int(batch_size))
    if len(sizes) > 1:
        raise InvalidInputError(f"inconsistent batch sizes: {sorted(sizes)}")
    b = sizes.pop() if sizes else 1
    if _single and b != 1:
        raise InvalidInputError("initial_state takes scalar params; use initial_states for batches")
    if len(seq) == 1:
        seq = seq * b
    dtype = _dtype(scene)
    r_max = max(float(np.max(p.radius)) for p in seq)
    if max_radius is not None:
        r_max = max(r_max, float(max_radius))
    cutoff = interaction_range(scene, r_max, params, max_rupture_separation)
    reach = cutoff + skin
    if scene.boundary.shortest_periodic_length <= 2.0 * reach:
        raise InvalidInputError(
            f"the box ({scene.boundary.shortest_periodic_length:g}) is too small for the neighbour "
            f"cutoff {cutoff:.4g} + skin {skin:g}: a periodic length must exceed {2 * reach:.4g}"
        )
    pos = jnp.asarray(np.stack([p.position for p in seq]), dtype)
    vel = jnp.asarray(
        np.stack([np.zeros_like(p.position) if p.velocity is None else p.velocity for p in seq]),
        dtype,
    )
    rad = jnp.asarray(np.stack([p.radius for p in seq]), dtype)
    spe = jnp.asarray(np.stack([p.species for p in seq]), jnp.int32)
    mob = jnp.asarray(np.stack([p.mobile for p in seq]), bool)
    nbrs, _ = neighbors.allocate_common(scene.boundary, cutoff, skin, pos, extra_capacity)
    cparams = _cast_params(scene, params)
    state = _compiled_assemble(scene, cutoff, float(skin), _param_axes(params))(
        pos, vel, rad, spe, mob, nbrs, cparams
    )
    if _single:
        state = jax.tree_util.tree_map(lambda x: x[0], state)
    return state


def _chunk_fn(scene: Scene, record: Record, n_records: int, every: int, axis_name, remat: bool,
              checked: bool = False, reverse_rules: bool = True, levels=None):
    advance_fn = advance.make_advance(scene, axis_name=axis_name, differentiated=remat,
                                      checked=checked, reverse_rules=reverse_rules,
                                      levels=levels)

    def interval(state, params):
        state = advance_fn(state, params, every)
        return state, observe(scene, record, state, params)

    if remat:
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
                                                       False, checked, levels=levels)))
    chunk = _with_energies(scene, _chunk_fn(scene, record, n_records, every, BATCH_AXIS, False,
                                            checked, levels=levels))
    return jax.jit(jax.vmap(chunk, in_axes=(0, param_axes), axis_name=BATCH_AXIS))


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
    reverse_rules: bool = True,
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

    ``reverse_rules`` (default): reverse mode uses the hand-written rule of the pair forces
    (:mod:`wetjax.sim.pair_adjoint`: Newton's third law turns the transposed gathers into
    gathers, nothing per slot is stored) and carries the Gear stack as five arrays; same values,
    faster gradients (benchmarks/gradient_cost.py). That rule has no forward mode: pass
    ``reverse_rules=False`` for ``jax.jvp``/``jax.jacfwd`` through a run (plain autodiff
    everywhere).
    """
    record = checked_record(scene, record)
    every = record.every or steps
    if steps % every:
        raise InvalidInputError("steps must be a multiple of record.every")
    chunk = _chunk_fn(scene, record, steps // every, every, axis_name, True,
                      reverse_rules=reverse_rules)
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


class RunResult(NamedTuple):
    """Final state, host-side records (leading axes: [batch,] record) and the time averages of
    an ``average`` (:class:`~wetjax.sim.averaging.Averages`; None without)."""

    state: SimState
    records: dict
    averages: Averages | None = None

    def __getitem__(self, key):  # result["kinetic_energy"]
        if isinstance(key, str):
            return self.records[key]
        return tuple.__getitem__(self, key)


def grown(scene: Scene, state: SimState, capacity: int) -> SimState:
    """The state with its list(s) rebuilt at its positions with at least ``capacity`` slots per
    disk (the extra capacity over the occupancy there is what it takes: a chunk that
    overflowed from a sparse start needs more than that start's occupancy)."""
    new, extra = reallocate(scene, state, 0)
    while new.neighbors.idx.shape[-1] < capacity:
        new, extra = reallocate(scene, state, extra + capacity - new.neighbors.idx.shape[-1])
    return new


def reallocate(scene: Scene, state: SimState, extra_capacity: int) -> tuple[SimState, int]:
    """New neighbour list(s) at the state's positions with more capacity, bridges carried over."""
    batched = state.batched
    pos = state.position if batched else state.position[None]
    nbrs, extra = neighbors.allocate_common(
        scene.boundary, state.cutoff, state.skin, pos, extra_capacity
    )
    if not batched:
        nbrs = jax.tree_util.tree_map(lambda x: x[0], nbrs)
    carry = jax.vmap(advance.carried_bridges) if batched else advance.carried_bridges
    mask, _ = carry(state, nbrs.idx)
    return state.replace(neighbors=nbrs, bridges=mask, reference_position=state.position), extra


def replicate(scene: Scene, state: SimState | Sequence[SimState],
              copies: int | None = None) -> SimState:
    """A batch built from evolved states (not from configurations): ``copies`` copies of one
    unbatched state, or a sequence of unbatched states of ``scene`` (replicas picked from
    earlier runs). Bridges (stretched ones included), counters and clocks are kept as they are,
    where ``initial_states`` would rebuild the bridges from contacts and drop stretched ones. A
    sequence gets one common neighbour capacity, each list rebuilt at its own positions."""
    if isinstance(state, SimState):
        if state.batched:
            raise InvalidInputError("replicate() takes an unbatched state (it is batched already)")
        if isinstance(copies, bool) or not isinstance(copies, int | np.integer) or copies < 1:
            raise InvalidInputError(f"copies must be an integer >= 1, got {copies!r}")
        return jax.tree_util.tree_map(lambda x: jnp.stack([x] * int(copies)), state)
    states = list(state)
    if copies is not None:
        raise InvalidInputError("pass copies only with a single state")
    if not states or any((not isinstance(s, SimState)) or s.batched for s in states):
        raise InvalidInputError("replicate() takes an unbatched state or a non-empty sequence "
                                "of unbatched states")
    if len({(s.n, s.cutoff, s.skin, s.bridges is None) for s in states}) > 1:
        raise InvalidInputError("these states cannot form one batch: they differ in disk "
                                "number, neighbour cutoff, skin or wetness")
    pos = jnp.stack([s.position for s in states])
    nbrs, _ = neighbors.allocate_common(scene.boundary, states[0].cutoff, states[0].skin, pos)
    out = []
    for k, s in enumerate(states):
        lst = jax.tree_util.tree_map(lambda x, k=k: x[k], nbrs)
        mask, lost = advance.carried_bridges(s, lst.idx)
        if int(lost):
            raise LostBridgeError(f"state {k}: {int(lost)} bridge(s) do not fit the common list")
        out.append(s.replace(neighbors=lst, bridges=mask, reference_position=s.position))
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *out)


def _check_cutoff(scene, state, params):
    """Raise if ``params`` need a longer interaction range than the state's list cutoff."""
    r_max = float(np.max(_host(state.radius)))
    needed = interaction_range(scene, r_max, params)
    if needed > state.cutoff * (1 + 1e-12):
        raise InvalidInputError(
            f"these parameters need an interaction range {needed:.4g} beyond the state's neighbour "
            f"cutoff {state.cutoff:.4g}: build the state with max_rupture_separation large enough"
        )


check_cutoff = _check_cutoff


class Progress:
    """A one-line progress bar on interactive terminals: simulated time, disk-steps per second and
    the time left, the line cleared before each rewrite. The first chunk of a run includes its
    compilation, so the bar says "compiling" until it ends and measures the rate from there on;
    :meth:`note` puts a message (a recompilation after the neighbour list grew) on the line.
    ``done``: steps already done before this bar started (a resumed job); ``stream``: where to
    write (default standard error; only a terminal gets a bar unless ``force``)."""

    CLEAR = "\r\033[K"  # carriage return, then erase to the end of the line

    def __init__(self, enabled: bool, total_steps: int, n_disks: int, done: int = 0,
                 stream=None, force: bool = False):
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled and (force or self.stream.isatty())
        self.total, self.n = total_steps, n_disks
        self.done = done
        self.rate_from: tuple[float, int] | None = None  # (clock, steps done) after chunk 1
        self.message = ""
        self.recompiling = False

    def _write(self, text: str, end: bool = False) -> None:
        if self.enabled:
            self.stream.write(self.CLEAR + text + ("\n" if end else ""))
            self.stream.flush()

    def begin(self, chunk_steps: int | None = None) -> None:
        """Before the first chunk of a run (when it is compiled); ``chunk_steps``: its length."""
        if self.rate_from is None:
            steps = self.total if chunk_steps is None else min(chunk_steps, self.total)
            self._write(f"compiling and running the first chunk ({steps} of {self.total} "
                        f"steps, {self.n} disks) ...")

    def note(self, message: str, recompiles: bool = True) -> None:
        """A message shown with the next update (and now). ``recompiles``: the next chunk
        includes a compilation, so the rate and the time left restart after it."""
        self.message = message
        self.recompiling = self.recompiling or recompiles
        self._write(message)

    def update(self, steps: int, sim_time: float) -> None:
        self.done += steps
        now = _time.perf_counter()
        frac = self.done / max(self.total, 1)
        bar = "#" * int(30 * min(frac, 1.0))
        head = f"[{bar:<30}] t={sim_time:.4g}"
        if self.rate_from is None or self.recompiling:  # this chunk included a compilation
            self.rate_from = (now, self.done)
            self.recompiling = False
            text = f"{head} (compiled; rate from the next chunk on)"
        else:
            clock, start = self.rate_from
            elapsed = max(now - clock, 1e-9)
            rate = (self.done - start) * self.n / elapsed
            left = (self.total - self.done) * elapsed / max(self.done - start, 1)
            text = f"{head} {rate:.3g} disk-steps/s, {left:.0f} s left"
        if self.message:
            text, self.message = f"{text}; {self.message}", ""
        self._write(text, end=self.done >= self.total)


def chunk_length(steps: int, record: Record, chunk_steps: int) -> int:
    """Steps per compiled chunk: a whole number of record intervals, about ``chunk_steps``."""
    unit = record.every or min(max(chunk_steps, 1), max(steps, 1))
    return max(unit, (chunk_steps // unit) * unit)


def _spread(state: SimState):
    """Twice the largest speed of a mobile disk relative to the mobile disks' centre of mass:
    a bound on any two disks' relative speed."""
    drift = observables.center_of_mass_velocity(None, state, None)
    dv = jnp.where(state.mobile[:, None], state.velocity - drift, 0.0)
    return 2.0 * jnp.sqrt(jnp.max(jnp.sum(dv * dv, axis=-1)))


_SPREAD = {False: jax.jit(_spread), True: jax.jit(jax.vmap(_spread))}


def _relative_speed_bound(state: SimState) -> float:
    """The largest relative speed two disks of any replica can have (host float)."""
    return float(np.max(_host(_SPREAD[state.batched](state))))


SLOTS = ("auto", "dense")
"""``run(slots=...)``: "auto" lets the fast path carry float64 neighbour slots in two levels
where it pays; "dense" keeps one dense block (an A/B of the layout: benchmarks/compare.py,
benchmarks/two_level_ab.py). Both give the same trajectory bit for bit."""

MAX_REGROWTHS = 6
"""Growths of the neighbour list for one chunk after which the run is declared unstable: each
adds a quarter, so six are 3.8x the slots a chunk started with; a chunk that still overflows
has disks crowding through each other, which no capacity repairs."""

LEVELS_HEADROOM = 1.5
"""Overflow columns of the two-level slots per disk over the main width at the start of a run
(plus 16): a flowing run's occupancies fluctuate, and an overflow costs a re-run and a
recompilation."""


_LEVELS_USED: dict = {}


def _levels(scene: Scene, state: SimState, headroom: float, slots: str = "auto"):
    """The two-level slots (W, M) the fast path uses for this state's list, or None (the dense
    slots). Float64 scenes only: with float32 pair arithmetic (``float32``, ``mixed``) the slots
    are cheap and the overflow block's own kernels ate the saving (5060 disks, alternating in
    one process: float32 dry 1.08x, wet 0.99x; mixed 1.23x, 1.08x of the dense slots' time).
    The levels last used for lists of this shape are kept while they still fit with a fifth of
    their columns to spare: (W, M) is part of the compiled chunk's key, and a run
    continued chunk by chunk (a benchmark, a ramp's plateaus) would otherwise recompile
    whenever the occupancies moved a little (seconds each)."""
    if slots == "dense" or scene.dtype != "float64":
        return None
    idx = _host(state.neighbors.idx)
    key = idx.shape[-2:]
    kept = _LEVELS_USED.get(key)
    if kept is not None and headroom == LEVELS_HEADROOM and neighbors.levels_fit(idx, *kept):
        return kept
    levels = neighbors.choose_levels(idx, headroom)
    _LEVELS_USED[key] = levels
    return levels


def run(
    scene: Scene,
    state: SimState,
    params: Params,
    steps: int,
    record: Record | None = None,
    *,
    chunk_steps: int = 10_000,
    progress: bool | Progress = False,
    on_chunk=None,
    average: Average | Averager | None = None,
    on_window=None,
    check_energy: bool = True,
    slots: str = "auto",
) -> RunResult:
    """Advance ``state`` by ``steps`` steps, recording ``record`` (a :class:`wetjax.Record`;
    None: only time and step at the end of every chunk) and averaging ``average`` (a
    :class:`wetjax.Average`: time averages accumulated in the loop, returned as
    ``result.averages``; or the :class:`~wetjax.sim.averaging.Averager` of an earlier run to
    continue its open windows, as a resumed job does). Windows are counted from the run's first
    step; steps after the last whole window are not reported. ``on_window(averages)`` is called
    on the host with the windows each chunk finished (stream them while a long run goes on).

    Batched states (from ``initial_states``) run as one vmapped program with one shared rebuild
    decision; parameters may then be 1-D arrays (one value per replica).

    ``on_chunk(state, records)`` is called on the host after every completed chunk with the
    state and that chunk's records (outputs and checkpoints hook in here); if it returns True the
    run stops there and returns what it has. ``progress``: a bar on interactive terminals (True,
    or a :class:`Progress` shared by several runs).

    Raises :class:`UnstableRunError` (with the step, the time and the last good state) when the
    run produces NaN or inf, :class:`FlowTooFastError` (one of them) when, after a chunk, two
    disks could move apart or together by more than half the neighbour skin in one step (the
    flow outgrew the time step), :class:`EnergyGrowthError` when a chunk created energy that
    neither the body forces injected nor the books account for (``check_energy``: more than
    ``ENERGY_GROWTH_FRACTION`` of the energies involved; an instability that no single step
    shows as a jump), and :class:`LostBridgeError` if a bridge ever leaves the list.

    ``slots``: the neighbour slots' layout in the loop, "auto" (two levels where they pay) or
    "dense" (``SLOTS``); the trajectory is the same bit for bit.
    """
    validate_params(params)
    if slots not in SLOTS:
        raise InvalidInputError(f"run: slots must be one of {SLOTS}, got {slots!r}")
    record = checked_record(scene, record)
    if not isinstance(steps, int | np.integer) or steps < 0:
        raise InvalidInputError(f"steps must be a non-negative integer, got {steps!r}")
    every = record.every
    if every is not None and steps % every:
        raise InvalidInputError("record.every must divide steps")
    _check_cutoff(scene, state, params)
    batched = state.batched
    if not batched and params.batch_size() is not None:
        raise InvalidInputError("batched params need a batched state (initial_states)")
    axes = _param_axes(params) if batched else None
    cparams = _cast_params(scene, params)
    averager = averager_for(scene, state, params, steps, record, average)
    if averager is None:
        chunk = chunk_length(steps, record, chunk_steps)
    else:
        unit = math.lcm(every or averager.average.sample_every, averager.average.sample_every)
        chunk = max(unit, (chunk_steps // unit) * unit)
    records: list[dict] = []
    headroom = LEVELS_HEADROOM
    regrown = 0  # growths of the list for the chunk at hand
    levels = _levels(scene, state, headroom, slots)
    bar = progress if isinstance(progress, Progress) else Progress(
        progress, steps, state.n * (state.derivatives.shape[0] if batched else 1))
    done = 0
    bar.begin(chunk)
    while done < steps:
        n = min(chunk, steps - done)
        n_rec, k = (1, n) if every is None else (n // every, every)
        if averager is None:
            def attempt(checked, n_rec=n_rec, k=k, state=state, levels=levels):
                new, recs, energies = _compiled_chunk(scene, record, n_rec, k, axes,
                                                      checked, levels)(state, cparams)
                return new, recs, None, None, energies
        else:
            taken, first_block = averager.chunk_arguments(int(np.max(_host(state.step))))
            n_slots = averaging.slots_in_chunk(averager.average, n // averager.average.sample_every)

            def attempt(checked, n_rec=n_rec, k=k, n_slots=n_slots, taken=taken,
                        first_block=first_block, state=state, levels=levels):
                fn = _compiled_averaged_chunk(scene, record, averager.average, n_rec, k, n_slots,
                                              axes, checked, levels)
                return fn(state, cparams, averager.ring, taken, first_block)

        new, recs, sums, ring, energies = attempt(False)
        overflow = bool(jnp.any(neighbors.overflowed(new.neighbors)))
        if not overflow and np.any(_host(new.failed_step) >= 0):
            # a block looked bad: re-run the chunk with every step checked (compiled only now),
            # which finds the exact step, or shows that the block was fine after all
            new, recs, sums, ring, energies = attempt(True)
            overflow = bool(jnp.any(neighbors.overflowed(new.neighbors)))
        if overflow:
            mesh = sharding.mesh_of(state)
            if neighbors.only_two_level_overflowed(new.neighbors):
                # the list had room, its overflow block did not: the same list, twice the
                # headroom for the disks beyond the main width (the sums are the same for any
                # levels, so a resumed run that chooses its own still matches bit for bit)
                headroom *= 2.0
                levels = _levels(scene, state, headroom, slots)
                bar.note("more overflow columns for the two-level slots: recompiling")
                continue
            # headroom: a quarter more slots than the list had, so that a densifying or
            # flowing run reallocates (and recompiles) rarely. A function of the state alone:
            # a run resumed from a checkpoint grows its list exactly as the uninterrupted run
            # does (the capacity is part of what the checkpoint restores)
            capacity = state.neighbors.idx.shape[-1]
            target = capacity + max(2, capacity // 4)
            regrown += 1
            if state.neighbors.idx.shape[-1] >= state.n or regrown > MAX_REGROWTHS:
                # a list holding every other disk cannot overflow by capacity: the chunk
                # itself went wrong (disks jumped through each other, out of the cells)
                raise UnstableRunError(
                    int(np.max(_host(state.step))), float(np.max(_host(state.time))), state,
                    concat(records, batched), message=(
                        f"the neighbour list kept overflowing ({regrown} times) after growing to "
                        f"{state.neighbors.idx.shape[-1]} slots per disk for {state.n} disks in "
                        f"the chunk from step {int(np.max(_host(state.step)))} (t = "
                        f"{float(np.max(_host(state.time))):.6g}): the disks crowd faster than "
                        "any list can follow, so the time step is too large for the speeds "
                        "reached; the state at the start of that chunk is attached"))
            if mesh is not None and not state.derivatives.is_fully_addressable:
                state = sharding.tree_to_host(state)  # split over processes: whole batch here
            state = grown(scene, state, target)
            levels = _levels(scene, state, headroom, slots)
            bar.note(f"neighbour list grown to {state.neighbors.idx.shape[-1]} slots per disk: "
                     "recompiling")
            if mesh is not None:  # keep a split batch split
                state = sharding.shard_batch(state, mesh)
            continue  # re-run this chunk with the larger list: no step is lost
        regrown = 0
        recs = sharding.tree_to_host(recs)
        failed = _host(new.failed_step)
        if np.any(failed >= 0):
            start = int(np.max(_host(state.step)))
            records.append(up_to(recs, start, k, batched))
            first = int(failed[failed >= 0].min())
            raise UnstableRunError(
                first, float(np.max(_host(new.time))), new, concat(records, batched)
            )
        if bool(jnp.any(new.books.lost_bridges > 0)):
            raise LostBridgeError(
                f"a bridged pair left the neighbour list before it ruptured, between steps "
                f"{int(np.max(_host(state.step)))} and {int(np.max(_host(new.step)))}: "
                "a disk moved further than the list's skin in one step, so the time step is too "
                "large for the speeds reached; the state at the start of that chunk is attached",
                state, concat(records, batched))
        if check_energy:
            # the records are joined only if the check fails (joining every chunk's records
            # at every chunk would grow quadratically with the run)
            _check_energy_growth(state, new, energies, lambda: concat(records, batched))
        if averager is not None:
            averager.add(sums, first_block)
            averager.ring = ring
            if on_window is not None:
                fresh = averager.pop_fresh()
                if fresh is not None:
                    on_window(fresh)
        speed = _relative_speed_bound(new)
        dt = max_value(params.dt)
        if speed * dt > FLOW_SKIN_FRACTION * new.skin:
            records.append(recs)
            raise FlowTooFastError(int(np.max(_host(new.step))),
                                   float(np.max(_host(new.time))), new,
                                   concat(records, batched), speed, dt, new.skin)
        records.append(recs)
        state = new
        done += n
        bar.update(n, float(np.max(_host(state.time))))
        if on_chunk is not None and on_chunk(state, recs):
            break
    return RunResult(state, concat(records, batched),
                     None if averager is None else averager.finished)


# the energy-growth check: a chunk whose total energy grew, beyond the work of the body forces
# minus what the books dissipated, by more than this fraction of the energies involved is
# unstable. Integration error at the guard's time steps is orders of magnitude smaller (the
# accuracy study: relative energy errors <= 1e-3 per unit time), a blow-up creates energy of
# the order of everything else.
ENERGY_GROWTH_FRACTION = 0.1


def _check_energy_growth(start: SimState, end: SimState, energies, records) -> None:
    """Raise :class:`EnergyGrowthError` if the chunk from ``start`` to ``end`` created energy
    (``records()``: the records up to ``start``, for the error)."""
    (ke0, u0, size0), (ke1, u1, size1) = (tuple(_host(x, float) for x in e) for e in energies)
    b0, b1 = start.books, end.books
    injected = _host(b1.injected, float) - _host(b0.injected, float)
    dissipated = _host(b1.dissipated, float) - _host(b0.dissipated, float)
    created = (ke1 + u1) - (ke0 + u0) - (injected - dissipated)
    # the energies involved: the potential's terms by size (repulsion and bridge energies
    # cancel in a resting wet pile, where |u| would make integration noise look like growth)
    scale = ke0 + size0 + ke1 + size1 + np.abs(injected) + np.abs(dissipated)
    bad = created > ENERGY_GROWTH_FRACTION * scale + 1e-12 * start.n
    if np.any(bad):
        k = int(np.argmax(np.where(bad, created / np.maximum(scale, 1e-300), -np.inf)))
        pick = (lambda x: float(np.ravel(x)[k])) if np.ndim(created) else float
        raise EnergyGrowthError(
            int(np.max(_host(start.step))), int(np.max(_host(end.step))),
            float(np.max(_host(start.time))), start, records(), pick(created),
            pick(ke1), pick(ke0), k if np.ndim(created) else None)


def averager_for(scene, state, params, steps, record, average) -> Averager | None:
    """The host side of ``average`` (an :class:`Average`, or the :class:`Averager` of a run to
    continue) for a run of ``steps`` steps from ``state``, checked against the scene, the run
    and ``record`` (a checked :class:`Record`)."""
    if average is None:
        return None
    if isinstance(average, Averager):
        averager = average
    elif isinstance(average, Average):
        average.check(scene, steps)
        batch = state.derivatives.shape[0] if state.batched else None
        averager = Averager(scene, average, int(np.max(_host(state.step))),
                            _host(state.time), _host(params.dt), batch)
    else:
        raise InvalidInputError(f"average must be a wetjax.Average, got {type(average).__name__}")
    spec = averager.average
    if steps % spec.sample_every:
        raise InvalidInputError(f"the run's {steps} steps are not a whole number of samples "
                                f"(Average.sample_every = {spec.sample_every})")
    if record.every is not None and record.every % spec.sample_every:
        raise InvalidInputError(f"record.every ({record.every}) must be a multiple of "
                                f"Average.sample_every ({spec.sample_every})")
    if averager.ring is None and spec.autocorrelation is not None:
        averager.ring = averaging.empty_ring(spec, state.time.dtype, averager.batch)
    return averager


def run_stages(
    scene: Scene,
    state: SimState,
    stages: Sequence[tuple[int, Params]],
    record: Record | None = None,
    *,
    chunk_steps: int = 10_000,
    progress: bool | Progress = False,
    on_chunk=None,
    average: Average | None = None,
) -> RunResult:
    """A protocol: ``stages`` = [(steps, params), ...] run one after the other with :func:`run`,
    each from the previous stage's final state (stages of 0 steps are skipped). ``record``,
    ``chunk_steps``, ``progress`` and ``on_chunk`` as for :func:`run`; the records of all stages
    are joined. ``average`` is taken over the last stage (the measurement after the
    preparation)."""
    records: list[dict] = []
    averages = None
    live = [(steps, params) for steps, params in stages if steps]
    for n, (steps, params) in enumerate(live):
        last = n == len(live) - 1
        res = run(scene, state, params, steps, record, chunk_steps=chunk_steps,
                  progress=progress, on_chunk=on_chunk, average=average if last else None)
        state = res.state
        records.append(res.records)
        averages = res.averages if last else averages
    return RunResult(state, concat(records, state.batched), averages)
