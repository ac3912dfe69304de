"""The engine is open to boundaries and laws of the user's own: each is a subclass of its
abstract base (wj.Boundary, wj.RepulsionLaw, wj.BodyForce) defined here, in the test file
alone, and the engine runs it through the same methods it calls on the built-in ones."""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
import pytest

import wetjax as wj
from wetjax.errors import InvalidInputError

wj.enable_float64()


@dataclass(frozen=True)
class Slab(wj.Boundary):
    """Periodic in x, a soft wall at y = 0 and at y = height (the user's own boundary)."""

    width: float
    height: float

    has_walls = True
    periodic_y = False
    bottom_wall = True

    @property
    def top_wall(self) -> float:
        return self.height

    @property
    def area(self) -> float:
        return self.width * self.height

    def displacement_xy(self, dx, dy):
        return dx - self.width * jnp.round(dx / self.width), dy

    def cell_positions(self, position):
        x = jnp.mod(position[:, 0], self.width)
        y = jnp.clip(position[:, 1], 0.0, self.height * (1.0 - 1e-12))
        return jnp.stack([x, y], axis=-1)

    @property
    def cell_box(self):
        return (float(self.width), float(self.height))

    def wall_force(self, position, radius, law, params):
        top, e_top = law.pair(self.height - position[:, 1], radius, radius, params)
        bottom, e_bottom = law.pair(position[:, 1], radius, radius, params)
        fy = jnp.zeros_like(position[:, 1]) - top + bottom
        return jnp.stack([jnp.zeros_like(fy), fy], axis=-1), jnp.zeros_like(fy) + e_top + e_bottom


@dataclass(frozen=True)
class Harmonic(wj.RepulsionLaw):
    """F = A R_i R_j / (R_i + R_j) delta (the user's own law: the linear spring)."""

    def pair(self, r, contact, reduced_radius, params):
        delta = contact - r
        positive = delta > 0
        force = params.stiffness * reduced_radius * jnp.where(positive, delta, 1.0)
        return (jnp.where(positive, force, 0.0),
                jnp.where(positive, force * jnp.where(positive, delta, 1.0) / 2.0, 0.0))

    def stiffness_at(self, overlap, reduced_radius, params):
        return params.stiffness * reduced_radius

    def overlap_for_energy(self, energy, reduced_radius, params):
        return math.sqrt(2.0 * energy / (params.stiffness * reduced_radius))


@dataclass(frozen=True)
class Push(wj.BodyForce):
    """A uniform force F0 along +x on every disk (the user's own body force)."""

    def force(self, position, mass, params, boundary):
        fx = jnp.full_like(position[:, 0], params.drive_amplitude)
        return jnp.stack([fx, jnp.zeros_like(fx)], axis=-1)

    def guard_force(self, layers, largest_mass, params):
        return "push", params.drive_amplitude * layers


def _slab_pile():
    particles, box = wj.configurations.random_box(24, 0.35, seed=3)
    return particles, box.width


def test_a_boundary_of_the_users_own_runs_like_the_built_in_one():
    """The Slab above against wj.Channel with a soft top and bottom wall at the same heights:
    the same trajectory bit for bit, and the same start checks (a disk above the wall)."""
    particles, width = _slab_pile()
    params = wj.Params(dt=5e-4, gravity=0.2, tilt=0.4)
    out = []
    for boundary in (Slab(width, width),
                     wj.Channel(width, top_wall=width, bottom_wall=True, wall="soft")):
        scene = wj.Scene(boundary, bridges="minimal", body_forces=("gravity",))
        state = wj.initial_state(scene, particles, params)
        out.append(wj.run(scene, state, params, 400).state)
    np.testing.assert_array_equal(out[0].position, out[1].position)
    np.testing.assert_array_equal(out[0].velocity, out[1].velocity)
    np.testing.assert_array_equal(out[0].bridges, out[1].bridges)
    pos = np.array(particles.position)
    pos[0, 1] = width + 1.0
    high = particles._replace(position=pos)
    with pytest.raises(InvalidInputError, match="top wall"):
        wj.initial_state(wj.Scene(Slab(width, width)), high, params)
    with pytest.raises(InvalidInputError, match="Boundary"):
        wj.Scene(object())


def test_a_law_and_a_body_force_of_the_users_own():
    """Harmonic above equals the built-in linear spring bit for bit; Push above drives the
    periodic box's total momentum by N F0 per unit time (pair forces cancel), and the
    time-step guard reads its force scale."""
    particles, box = wj.configurations.random_box(24, 0.35, seed=3)
    params = wj.Params(dt=5e-4, stiffness=1e3)
    out = []
    for law in (Harmonic(), wj.Spring(1.0)):
        scene = wj.Scene(box, repulsion=law, bridges="minimal")
        state = wj.initial_state(scene, wj.configurations.thermal_velocities(particles, 0.05,
                                                                             seed=1), params)
        out.append(wj.run(scene, state, params, 300).state)
    np.testing.assert_array_equal(out[0].position, out[1].position)
    np.testing.assert_array_equal(out[0].velocity, out[1].velocity)

    f0 = 0.01
    scene = wj.Scene(box, repulsion="hertz", bridges="minimal", body_forces=(Push(),))
    pushed = params.replace(drive_amplitude=f0)
    state = wj.initial_state(scene, particles, pushed)
    end = wj.run(scene, state, pushed, 400).state
    mass = np.asarray(end.mass)
    momentum = np.sum(mass[:, None] * np.asarray(end.velocity), 0)
    t = float(end.time)
    np.testing.assert_allclose(momentum, [len(mass) * f0 * t, 0.0], rtol=1e-9, atol=1e-12)
    # the guard reads the push's force scale: a strong push presses Hertz contacts deeper,
    # where they are stiffer, and lowers the stable step; one no contact can carry is refused
    from wetjax.model.stability import max_stable_time_step

    assert (max_stable_time_step(scene, particles, params.replace(drive_amplitude=10.0))
            < max_stable_time_step(scene, particles, pushed))
    with pytest.raises(InvalidInputError, match="cannot carry the push"):
        max_stable_time_step(scene, particles, params.replace(drive_amplitude=1e4))
    with pytest.raises(InvalidInputError, match="unknown repulsion law"):
        wj.Scene(box, repulsion=3.0)
