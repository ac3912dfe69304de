"""Preparation protocols built on the runner.

``grow`` is the Lubachevsky-Stillinger-type compression of section 4.1.1 (step 2): the disks are
blown up in small stages at fixed box size while drag and viscoelastic damping remove the
injected energy. ``dense_packing`` chains random sequential addition and growth to reach area
fractions beyond RSA (up to random close packing, ~0.84).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..errors import InvalidInputError
from ..model.boundaries import Channel, PeriodicBox
from ..model.parameters import Params
from ..model.particles import Particles
from ..model.scene import Scene
from . import configurations as scenes


def _runner():
    """(initial_state, run), imported when a protocol runs: the scene-file reader lists these
    builders, and reading a file should not load the step (and jax-md with it)."""
    from ..sim.runner import initial_state, run

    return initial_state, run


def grow(scene: Scene, particles: Particles, params: Params, target_radius, *,
         stages: int = 20, steps_per_stage: int = 400, relax_steps: int = 2000) -> Particles:
    """Inflate radii from ``particles.radius`` to ``target_radius`` in ``stages`` equal steps of
    area, running ``steps_per_stage`` steps after each (the scene should carry drag and/or
    damping), then ``relax_steps`` more at full size. One compiled program serves all stages:
    the neighbour cutoff is sized for the final radii. Returns the grown configuration at rest."""
    r0 = np.asarray(particles.radius, float)
    r1 = np.broadcast_to(np.asarray(target_radius, float), r0.shape)
    if np.any(r1 < r0):
        raise InvalidInputError("grow only inflates: target radii must not be smaller")
    initial_state, run = _runner()
    state = initial_state(scene, particles, params, max_radius=float(r1.max()), check_dt=False)
    for k in range(1, stages + 1):
        f = k / stages
        radius = np.sqrt((1 - f) * r0**2 + f * r1**2)
        r = jnp.asarray(radius, state.radius.dtype)
        state = state.replace(radius=r, mass=jnp.pi * r * r)
        state = run(scene, state, params, steps_per_stage, chunk_steps=steps_per_stage).state
    state = run(scene, state, params, relax_steps, chunk_steps=steps_per_stage).state
    return Particles(np.asarray(state.position), np.asarray(state.radius),
                     np.asarray(state.species), np.asarray(state.mobile), None)


def dense_packing(n: int, area_fraction: float, *, seed: int = 0, ratio: float = 1.4,
                  stages: int = 20) -> tuple[Particles, object]:
    """A bidisperse periodic packing at ``area_fraction`` (up to ~0.84): RSA at 0.5 in the final
    box, then growth with drag and damping (Hertz, A = 1e3, dt = 2e-4)."""
    if not (0 < area_fraction < scenes.HEXAGONAL_PACKING):
        raise InvalidInputError(f"area fraction {area_fraction} cannot be packed with disks")
    if area_fraction > 0.86:
        raise InvalidInputError(f"area fraction {area_fraction} is beyond random close packing")
    start = min(0.5, area_fraction)
    final_radius, _ = scenes.bidisperse_radii(n, ratio)
    particles, box = scenes.random_box(n, area_fraction, bidisperse=True, ratio=ratio,
                                       seed=seed) if area_fraction <= scenes.RSA_REACH else (
        None, None)
    if particles is None:
        # RSA with radii shrunk to the starting fraction, in the box of the final fraction
        area = float(np.sum(np.pi * final_radius**2)) / area_fraction
        width = math.sqrt(area)
        small = scenes.random_box(n, start, bidisperse=True, ratio=ratio, seed=seed)[0]
        scale = width / math.sqrt(float(np.sum(np.pi * small.radius**2)) / start)
        particles = small._replace(position=small.position * scale,
                                   radius=final_radius * math.sqrt(start / area_fraction))
        box = PeriodicBox(width)
        scene = Scene(box, repulsion="hertz", drag=True, damping=True)
        params = Params(dt=2e-4, drag=0.5, damping=1.0)
        particles = grow(scene, particles, params, final_radius, stages=stages)
    return particles, box


def _max_speed(state) -> float:
    v = np.asarray(state.velocity)[np.asarray(state.mobile)]
    return float(np.sqrt(np.max(np.sum(v * v, axis=-1)))) if v.size else 0.0


def sedimented_pile(n: int, *, width: float = 18.0, seed: int = 0, ratio: float = 1.4,
                    gravity: float = 0.3, bridges: bool = True, dt: float = 5e-4,
                    times: tuple[float, float, float] = (67.0, 133.0, 200.0),
                    floor_tolerance: float = 0.02,
                    repulsion: str = "nonlinear_spring", stiffness: float = 1e3,
                    rest_speed: float = 1e-3,
                    max_extra_time: float = 400.0, top_wall: float | None = None,
                    bottom_wall: bool = False, wall: str = "soft",
                    trace: list | None = None) -> tuple[Particles, object]:
    """A bidisperse pile prepared as in section 2.4 / Table 2.1.

    Random sequential addition of n disks (half small, half large, ratio 1.4) into a
    ``width``-wide periodic channel at area fraction 0.3; then, on a flat bottom wall:
    0 < t < t1 equilibration (g = 0, b = 0), t1 < t < t2 sedimentation (g, b = 0.5),
    t2 < t < t3 sedimentation with bridges (f_LB = 1) if ``bridges``; finally the disks touching
    the bottom wall are immobilized and the wall removed. Returns (particles at rest, channel).
    ``repulsion`` and ``stiffness`` (A, default 1e3) name the contact law of the scenes the
    pile is meant for: a pile run under a stiffer law than it settled in starts with its
    contacts pushed apart (chapter 3's loops: docs/results/chapter3.md).
    The last stage is extended in steps of t = 5 until no disk moves faster than
    ``rest_speed`` (at most ``max_extra_time``, then InvalidInputError): immobilizing the floor
    of a pile that is still falling leaves it settling during the tilt (measured: shortened
    protocols gave N = 300 piles that ran away at 1 deg).

    The channel of chapter 3: ``top_wall`` = H puts the reflective wall at height H over the
    sedimented pile (refused, naming the height needed, if a disk would touch it: the wall is
    placed after the preparation, so it must clear the pile); ``bottom_wall`` keeps a flat wall at
    y = 0 under the immobilized floor, which catches disks that tunnel between floor disks;
    ``wall`` is the top wall's kind (:class:`~wetjax.model.boundaries.Channel`: "soft",
    "specular" or "bounce_back"; docs/results/chapter3.md).

    ``trace``: a list that receives, stage by stage, ``(stage, records)`` with the time and the
    centre of mass of the disks every t = 0.5 (Fig. 2.13's path; stages "equilibration",
    "sedimentation", "bridges" or "sedimentation, dry" and "rest" for each extension).
    """
    _check_pile_walls(top_wall, wall)
    radius, species = scenes.bidisperse_radii(n, ratio)
    area = float(np.sum(np.pi * radius**2)) / 0.3
    height = area / width
    pos = _rsa_in_channel(radius, width, height, np.random.default_rng(seed))
    settling_box = Channel(width, cell_height=height + 2.0, bottom_wall=True)
    particles = Particles(pos, radius, species, np.ones(n, bool), None)
    scene = Scene(settling_box, repulsion=repulsion, bridges="minimal" if bridges else None,
                  drag=True, body_forces="gravity")
    params = Params(dt=dt, gravity=0.0, drag=0.0, capillary_force=0.0, stiffness=stiffness)
    initial_state, run = _runner()
    stage = _stage_runner(run, scene, dt, trace)
    state = initial_state(scene, particles, params)
    t1, t2, t3 = times
    state = stage("equilibration", state, params, t1)
    params = params.replace(gravity=gravity, drag=0.5)
    state = stage("sedimentation", state, params, t2 - t1)
    params = params.replace(capillary_force=1.0 if bridges else 0.0)
    state = stage("bridges" if bridges else "sedimentation, dry", state, params, t3 - t2)
    state = _pile_at_rest(stage, state, params, rest_speed, max_extra_time, t3)
    return _floor_fixed(state, width, floor_tolerance, top_wall, bottom_wall, wall)


def _check_pile_walls(top_wall, wall: str) -> None:
    """Nothing; raises InvalidInputError for a top wall :func:`sedimented_pile` refuses."""
    if top_wall is not None and not (isinstance(top_wall, int | float)
                                     and 0 < top_wall < float("inf")):
        raise InvalidInputError(f"top_wall must be a finite height > 0 or None, got {top_wall!r}")
    if wall not in Channel.WALLS:
        raise InvalidInputError(f"wall must be one of {Channel.WALLS}, got {wall!r}")


def _stage_runner(run, scene: Scene, dt: float, trace: list | None):
    """The function (name, state, params, duration) -> the state after ``duration`` (time
    units, steps of ``dt``) of ``scene``, which appends (name, centre-of-mass records every
    t = 0.5) to ``trace`` unless it is None."""
    record = None
    if trace is not None:
        from ..sim.recording import Record

        record = Record(("center_of_mass",), every=max(1, int(round(0.5 / dt))))

    def stage(name, state, params, duration):
        result = run(scene, state, params, int(round(duration / dt)), record)
        if trace is not None:
            trace.append((name, result.records))
        return result.state

    return stage


def _rsa_in_channel(radius, width: float, height: float, rng) -> np.ndarray:
    """(n, 2) disk centres placed by random sequential addition, without overlap, in a
    ``width``-periodic strip of ``height`` (diameters); raises InvalidInputError if a disk
    finds no place in 100 000 tries."""
    n = len(radius)
    pos = np.zeros((n, 2))
    for k in range(n):
        for _ in range(100_000):
            trial = np.array([rng.random() * width,
                              radius[k] + rng.random() * (height - 2 * radius[k])])
            d = trial - pos[:k]
            d[:, 0] -= width * np.round(d[:, 0] / width)
            if not k or np.all(np.sum(d * d, 1) >= (radius[k] + radius[:k]) ** 2):
                pos[k] = trial
                break
        else:
            raise InvalidInputError("random sequential addition failed: lower n")
    return pos


def _pile_at_rest(stage, state, params, rest_speed: float, max_extra_time: float, t3: float):
    """The state after the last stage extended by t = 5 (``stage("rest", ...)``) until no disk
    moves faster than ``rest_speed``; raises InvalidInputError after ``max_extra_time``."""
    # the pile must be at rest before its floor is fixed: a tall RSA column falls at the drag's
    # terminal speed (~g/b), so short protocols are extended (same conditions) until it is
    extra, step = 0.0, 5.0
    while _max_speed(state) > rest_speed:
        if extra >= max_extra_time:
            raise InvalidInputError(
                f"the pile is still moving (max speed {_max_speed(state):.3g} > {rest_speed:g}) "
                f"after t = {t3 + extra:g}: lengthen the sedimentation times")
        state = stage("rest", state, params, step)
        extra += step
    return state


def _floor_fixed(state, width: float, floor_tolerance: float, top_wall, bottom_wall: bool,
                 wall: str) -> tuple[Particles, Channel]:
    """(particles with the disks within ``floor_tolerance`` of y = 0 immobilized, the channel
    over them: top wall at ``top_wall``, or open 2 diameters above the pile's top)."""
    pos = np.asarray(state.position)
    r = np.asarray(state.radius)
    floor = pos[:, 1] - r < floor_tolerance
    out = Particles(pos, r, np.asarray(state.species), ~floor, None)
    top = float(np.max(pos[:, 1] + r))
    if top_wall is None:
        return out, Channel(width, cell_height=top + 2.0, bottom_wall=bottom_wall)
    if top_wall <= top:
        raise InvalidInputError(
            f"top_wall = {top_wall:g} cuts the sedimented pile, whose top is at y = {top:.3f}: "
            "choose a higher wall")
    return out, Channel(width, top_wall=float(top_wall), bottom_wall=bottom_wall, wall=wall)


def disks_for(area_fraction: float, width: float, ratio: float = 1.4) -> int:
    """The even number of bidisperse disks (equal numbers, mean diameter 1) whose area fraction
    in a ``width`` x ``width`` box is closest to ``area_fraction``. (The thesis's N = 506 at
    L = 18, phi = 0.70 is not consistent with a unit mean diameter: 282 disks are.)"""
    radius, _ = scenes.bidisperse_radii(2, ratio)
    pair_area = float(np.sum(np.pi * radius**2))  # one small and one large disk
    pairs = max(1, round(area_fraction * width * width / pair_area))
    return 2 * pairs


class PreparedBox(NamedTuple):
    """The isochoric box of chapter 4 after the Table 4.1 preparation, at rest at t = t2:
    ``scene`` (wet, drag, cosine drive), ``state`` (bridges between touching disks tracked
    during the preparation), ``params`` for the driven stage (F0 = 0 here: set
    ``drive_amplitude``; b = 0, f_LB = 1), the disk number and the exact area fraction."""

    scene: Scene
    state: object
    params: Params
    n: int
    area_fraction: float
    max_overlap: float
    max_speed: float


def isochoric_box(area_fraction: float, width: float, *, seed: int = 0, ratio: float = 1.4,
                  dt: float = 2e-4, drag: float = 1.0, times: tuple[float, float] = (20.0, 100.0),
                  rsa_fraction: float = 0.45, rupture_separation: float = 0.01,
                  growth_stages: int = 40, rest_speed: float = 1e-3,
                  max_extra_time: float = 200.0, dtype: str = "float64") -> PreparedBox:
    """Table 4.1: a bidisperse wet periodic L x L box (radius ratio 1.4, equal numbers,
    non-linear spring A = 1e3, minimal bridges) at ``area_fraction``, prepared at rest.

    N follows from phi and L (:func:`disks_for`; the exact phi is returned). Random sequential
    addition (species alternating) places the disks with radii shrunk to ``rsa_fraction`` in the
    final box (RSA jams near 0.55 for these disks; the thesis's 0.62 is not reached by RSA
    alone), then the radii grow in ``growth_stages`` steps of equal area until t1 (the
    Lubachevsky-Stillinger blow-up; the drag b removes the injected energy, the thesis's
    "thermostat"), and the drag stays on at full size until t2 (F0 = 0, f_LB = 0 throughout).
    Bridges are tracked during the preparation (the mask forms on contact and ruptures beyond
    S_c, with no force while f_LB = 0), as Fig. 4.1 shows bridges right after the blow-up. The
    last stage is extended until no disk moves faster than ``rest_speed``."""
    from ..model import stability

    _check_box_input(area_fraction, width, times)
    t1, t2 = times
    n = disks_for(area_fraction, width, ratio)
    radius, species = scenes.bidisperse_radii(n, ratio)
    phi = float(np.sum(np.pi * radius**2)) / (width * width)
    start = min(rsa_fraction, phi)
    shrink = math.sqrt(start / phi)
    rng = np.random.default_rng(seed)
    small = radius * shrink
    pos = _rsa_in_box(small, width, rng, start)
    box = PeriodicBox(float(width))
    scene = Scene(box, repulsion="nonlinear_spring", bridges="minimal", drag=True,
                  body_forces=("cosine_drive",), dtype=dtype)
    prep = Params(dt=dt, stiffness=1e3, capillary_force=0.0, drag=drag,
                  rupture_separation=rupture_separation, drive_amplitude=0.0)
    particles = Particles(pos, small, species, np.ones(n, bool), None)
    initial_state, run = _runner()
    # the guard judges the grown packing; the shrunken start has no contact at all
    stability.check_time_step(scene, particles._replace(radius=radius), prep)
    state = initial_state(scene, particles, prep, max_radius=float(radius.max()),
                          check_dt=False)
    steps = max(1, int(round(t1 / dt / growth_stages)))
    state = _blown_up(run, scene, state, prep, small, radius, growth_stages, steps)
    # every run below uses chunks of the growth stages' length: one compiled program
    rest = int(round((t2 - t1) / dt / steps)) * steps
    if rest:
        state = run(scene, state, prep, rest, chunk_steps=steps).state
    state = _box_at_rest(run, scene, state, prep, dt, steps, rest_speed, max_extra_time, t2)
    drive = prep.replace(capillary_force=1.0, drag=0.0)
    return PreparedBox(scene, state, drive, n, phi, _max_overlap(box, state), _max_speed(state))


def _check_box_input(area_fraction: float, width: float, times) -> None:
    """Nothing; raises InvalidInputError for an input :func:`isochoric_box` refuses."""
    if not (0 < area_fraction <= 0.84):
        raise InvalidInputError(f"area fraction {area_fraction!r} must lie in (0, 0.84] (random "
                                "close packing)")
    if not (isinstance(width, int | float) and math.isfinite(width) and width > 0):
        raise InvalidInputError(f"width must be a finite length > 0, got {width!r}")
    t1, t2 = times
    if not (0 < t1 < t2):
        raise InvalidInputError(f"times must be 0 < t1 < t2, got {times!r}")


def _rsa_in_box(small, width: float, rng, start: float) -> np.ndarray:
    """(n, 2) centres of disks of radii ``small`` placed by random sequential addition,
    without overlap, in the periodic ``width`` x ``width`` box (diameters); raises
    InvalidInputError if a disk finds no place in 10^6 tries (``start``: the area fraction,
    for the message)."""
    n = len(small)
    pos = np.zeros((n, 2))
    for k in range(n):
        for _ in range(1_000_000):
            trial = rng.random(2) * width
            d = trial - pos[:k]
            d -= width * np.round(d / width)
            if not k or np.all(np.sum(d * d, 1) >= (small[k] + small[:k]) ** 2):
                pos[k] = trial
                break
        else:
            raise InvalidInputError(f"random sequential addition placed only {k} of {n} disks at "
                                    f"area fraction {start}: lower rsa_fraction")
    return pos


def _blown_up(run, scene: Scene, state, prep: Params, small, radius, growth_stages: int,
              steps: int):
    """The state after the radii grew from ``small`` to ``radius`` in ``growth_stages``
    steps of equal area, ``steps`` time steps after each."""
    for k in range(1, growth_stages + 1):
        f = k / growth_stages
        r = jnp.asarray(np.sqrt((1 - f) * small**2 + f * radius**2), state.radius.dtype)
        state = state.replace(radius=r, mass=jnp.pi * r * r)
        state = run(scene, state, prep, steps, chunk_steps=steps).state
    return state


def _box_at_rest(run, scene: Scene, state, prep: Params, dt: float, steps: int,
                 rest_speed: float, max_extra_time: float, t2: float):
    """The state run on (in chunks of ``steps`` time steps ``dt``, ~t = 10 at a time) until no
    disk moves faster than ``rest_speed``; raises InvalidInputError after ``max_extra_time``."""
    extra, more = 0.0, max(steps, int(round(10.0 / dt / steps)) * steps)
    while _max_speed(state) > rest_speed:
        if extra >= max_extra_time:
            raise InvalidInputError(f"the box is still moving (max speed {_max_speed(state):.3g}) "
                                    f"after t = {t2 + extra:g}: lengthen the preparation")
        state = run(scene, state, prep, more, chunk_steps=steps).state
        extra += more * dt
    return state


def _max_overlap(box, state) -> float:
    """The largest overlap of two disks relative to the smaller radius (host, all pairs)."""
    pos = np.asarray(state.position)
    r = np.asarray(state.radius)
    d = pos[:, None] - pos[None]
    d -= box.width * np.round(d / box.width)
    dist = np.sqrt(np.sum(d * d, -1))
    overlap = (r[:, None] + r[None] - dist) / np.minimum(r[:, None], r[None])
    np.fill_diagonal(overlap, -np.inf)
    return float(max(np.max(overlap), 0.0))


def isochoric_packing(area_fraction: float, width: float, *, seed: int = 0, ratio: float = 1.4,
                      dt: float = 2e-4, times: tuple[float, float] = (20.0, 100.0),
                      rsa_fraction: float = 0.45) -> tuple[Particles, PeriodicBox]:
    """:func:`isochoric_box` as a scene-file builder: the prepared disks (at rest) and the box.
    A job rebuilds the bridges from contacts at its start (bridges stretched during the
    preparation are not kept; use the Python protocol for the exact state)."""
    prepared = isochoric_box(area_fraction, width, seed=seed, ratio=ratio, dt=dt, times=times,
                             rsa_fraction=rsa_fraction)
    s = prepared.state
    particles = Particles(np.asarray(s.position), np.asarray(s.radius), np.asarray(s.species),
                          np.asarray(s.mobile), np.asarray(s.velocity))
    return particles, prepared.scene.boundary
