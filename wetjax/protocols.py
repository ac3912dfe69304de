"""Preparation protocols built on the runner.

``grow`` is the Lubachevsky-Stillinger-type compression of section 4.1.1 (step 2): the disks are
blown up in small stages at fixed box size while drag and viscoelastic damping remove the
injected energy. ``dense_packing`` chains random sequential addition and growth to reach area
fractions beyond RSA (up to random close packing, ~0.84).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from . import scenes
from .errors import InvalidInputError
from .parameters import Params
from .particles import Particles
from .runner import initial_state, run
from .scene import Scene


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
        from .boundaries import PeriodicBox

        box = PeriodicBox(width)
        scene = Scene(box, repulsion="hertz", drag=True, damping=True)
        params = Params(dt=2e-4, drag=0.5, damping=1.0)
        particles = grow(scene, particles, params, final_radius, stages=stages)
    return particles, box
