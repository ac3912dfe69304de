"""Initial states: a start validated (inputs, overlaps, the time-step guard, float64), the state
assembled (neighbour list, bridges at contact, Gear's stack started cold near contact onset),
batches of them; growing a state's neighbour list and replicating evolved states."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import (
    InvalidInputError,
    LostBridgeError,
)
from ..model import stability
from ..model.forces import SMOOTH_CUTOFF_WIDTHS
from ..model.parameters import Params, max_value, validate_params
from ..model.particles import MAX_START_OVERLAP, Particles, validate_particles, worst_overlap
from ..model.scene import Scene
from . import advance, compile_budget, evaluate, layouts, neighbors, sharding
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
    _check_wall_shift(scene.boundary, particles_seq, params)


def _check_wall_shift(boundary, particles_seq, params) -> None:
    """A shifted top wall (``Params.top_wall_shift``) may only come down, and not onto a disk:
    the time-step guard and the cell list are sized for the static wall."""
    shift = np.asarray(params.top_wall_shift, dtype=float)
    if not np.any(shift != 0):
        return
    if boundary.top_wall is None:
        raise InvalidInputError("Params.top_wall_shift moves a top wall, and this boundary has "
                                "none")
    if np.any(shift > 0):
        raise InvalidInputError(
            f"Params.top_wall_shift must be <= 0 (got {shift.max():g}): give the channel the "
            "tallest wall of the batch and shift the others down")
    top = max(float(np.max(np.asarray(p.position)[:, 1] + np.asarray(p.radius)))
              for p in particles_seq)
    if float(boundary.top_wall + shift.min()) < top:
        raise InvalidInputError(
            f"Params.top_wall_shift = {shift.min():g} puts the top wall at "
            f"{boundary.top_wall + shift.min():g}, below the top of the disks ({top:.4g})")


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


compile_budget.register_cache(_compiled_assemble.cache_clear)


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


def grown(scene: Scene, state: SimState, capacity: int) -> SimState:
    """The state with its list(s) rebuilt at its positions with at least ``capacity`` slots per
    disk (the extra capacity over the occupancy there is what it takes: a chunk that
    overflowed from a sparse start needs more than that start's occupancy)."""
    new, extra = reallocate(scene, state, 0)
    while (width := new.neighbors.idx.shape[-1]) < capacity:
        new, extra = reallocate(scene, state, extra + capacity - width)
        if new.neighbors.idx.shape[-1] <= width:
            # jax-md caps a list at its candidates (the disks of the neighbouring cells): there
            # is no longer list to build, and asking again compiled a new program per try, for
            # ever (two disks in a box: a segfault after ~5,000 programs, compile_budget.py)
            break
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
