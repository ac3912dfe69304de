"""The hand-written reverse mode of the pair forces (wetjax.sim.pair_adjoint) against autodiff.

Both run the same steps (``simulate(..., differentiation=wetjax.FORWARD)`` differentiates the
same code with JAX's own transposes), so the gradients agree to rounding. The systems are small
and short but make contacts, form and break bridges, damp, touch walls and carry immobile disks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import fusion_emitters

import wetjax as wj
from wetjax import configurations as scenes
from wetjax.sim import evaluate, neighbors

KINETIC = ("kinetic_energy",)
COM = ("center_of_mass",)


def _gradients(scene, state, base, names, steps, record, loss):
    def outcome(values, derivatives, reverse_rules):
        params = base.replace(**dict(zip(names, values, strict=True)))
        start = state.replace(derivatives=derivatives)
        final, records = wj.simulate(scene, start, params, steps, record,
                                     differentiation=wj.REVERSE if reverse_rules else wj.FORWARD)
        return loss(final, records)

    x0 = jnp.asarray([getattr(base, n) for n in names])
    out = {}
    for rules in (True, False):
        f = jax.jit(jax.value_and_grad(lambda x, d, r=rules: outcome(x, d, r), argnums=(0, 1)))
        value, (g_params, g_state) = f(x0, state.derivatives)
        out[rules] = (float(value), np.asarray(g_params), np.asarray(g_state))
    return out


def _assert_same(out):
    (v1, p1, s1), (v0, p0, s0) = out[True], out[False]
    assert v1 == v0  # the same forward run, bit for bit
    assert np.all(np.isfinite(p1)) and np.all(np.isfinite(s1))
    assert np.any(p1 != 0) and np.any(s1 != 0)
    np.testing.assert_allclose(p1, p0, rtol=1e-8, atol=1e-12 * np.max(np.abs(p0)))
    np.testing.assert_allclose(s1, s0, rtol=1e-7, atol=1e-10 * np.max(np.abs(s0)))


@fusion_emitters
def test_periodic_soulie_bridges_damping_and_drag():
    particles, box = scenes.random_box(24, 0.45, seed=3)
    particles = scenes.thermal_velocities(particles, 2.0, seed=1)
    scene = wj.Scene(box, repulsion="hertz", bridges="soulie", damping=True, drag=True)
    base = wj.Params(dt=5e-4, rupture_separation=0.1, drag=0.2, damping=0.5,
                     surface_tension=0.3)
    state = wj.initial_state(scene, particles, base, extra_capacity=4)
    names = ("stiffness", "damping", "surface_tension", "rupture_separation", "drag", "soulie_a")
    out = _gradients(scene, state, base, names, 800, wj.Record(KINETIC, every=200),
                     lambda final, rec: rec["kinetic_energy"][-1]
                     + jnp.sum(jnp.sin(final.position[:, 0])))
    final, _ = wj.simulate(scene, state, base, 800, wj.Record(KINETIC, every=200))
    assert int(final.books.bridges_formed) > 0 and int(final.books.bridges_ruptured) > 0
    _assert_same(out)


def test_channel_with_walls_floor_gravity_and_smooth_bridges():
    particles, channel = scenes.regular_pile(2, per_layer=6, top_wall=4.0)
    scene = wj.Scene(channel, repulsion="nonlinear_spring_smooth", bridges="minimal_smooth",
                     body_forces=("gravity",), drag=True)
    base = wj.Params(dt=2e-4, gravity=0.6, tilt=0.4, rupture_separation=0.02,
                     rupture_width=4e-3, drag=0.5)
    state = wj.initial_state(scene, particles, base, max_rupture_separation=0.1)
    names = ("gravity", "tilt", "capillary_force", "rupture_separation", "stiffness")
    out = _gradients(scene, state, base, names, 1000, wj.Record(COM, every=250),
                     lambda final, rec: rec["center_of_mass"][-1, 0]
                     + 2.0 * rec["center_of_mass"][-1, 1])
    _assert_same(out)


def test_verlet_dry_box():
    particles, box = scenes.random_box(20, 0.45, seed=5, bidisperse=False)
    particles = scenes.thermal_velocities(particles, 1.0, seed=2)
    scene = wj.Scene(box, repulsion="linear_spring", integrator="verlet")
    base = wj.Params(dt=5e-4)
    state = wj.initial_state(scene, particles, base)
    out = _gradients(scene, state, base, ("stiffness",), 600, wj.Record(KINETIC, every=200),
                     lambda final, rec: jnp.sum(final.position[:, 0] * final.velocity[:, 1]))
    _assert_same(out)


def test_the_lists_are_symmetric_and_the_constants_recomputable():
    """The preconditions of the rule: every pair in both rows, the float slot constants equal to
    what the reverse pass recomputes."""
    particles, box = scenes.random_box(60, 0.45, seed=0)
    scene = wj.Scene(box, bridges="minimal")
    state = wj.initial_state(scene, particles, wj.Params())
    idx = np.asarray(state.neighbors.idx)
    n = idx.shape[0]
    pairs = {(i, int(j)) for i in range(n) for j in idx[i] if j < n}
    assert pairs and all((j, i) in pairs for i, j in pairs)
    contact, reduced = neighbors.pair_constants(state.radius, state.slots.partner)
    assert np.array_equal(np.asarray(contact), np.asarray(state.slots.contact))
    assert np.array_equal(np.asarray(reduced), np.asarray(state.slots.reduced_radius))
    constants = evaluate.slot_constants(scene, state.radius, state.slots.partner)
    assert constants[2] is None and constants[3] is None  # the minimal bridge needs no radii


def test_forward_mode_needs_plain_autodiff():
    particles, box = scenes.random_box(12, 0.4, seed=1)
    particles = scenes.thermal_velocities(particles, 1.0)
    scene = wj.Scene(box, bridges="minimal")
    base = wj.Params(dt=5e-4)
    state = wj.initial_state(scene, particles, base)

    def energy(stiffness, reverse_rules):
        _, rec = wj.simulate(scene, state, base.replace(stiffness=stiffness), 200,
                             wj.Record(KINETIC, every=100),
                             differentiation=wj.REVERSE if reverse_rules else wj.FORWARD)
        return rec["kinetic_energy"][-1]

    tangent = jax.jvp(lambda k: energy(k, False), (1e3,), (1.0,))[1]
    assert np.isfinite(float(tangent))
    assert float(tangent) == pytest.approx(float(jax.grad(lambda k: energy(k, True))(1e3)),
                                           rel=1e-8)
    with pytest.raises(TypeError, match="forward-mode"):
        jax.jvp(lambda k: energy(k, True), (1e3,), (1.0,))


def test_simulate_takes_a_differentiation_object_and_refuses_a_flag(gas):
    """The gradient choice is one option object (wj.REVERSE, wj.FORWARD); a bare flag is
    refused before anything compiles."""
    particles, box = gas
    scene = wj.Scene(box)
    params = wj.Params(dt=1e-3)
    state = wj.initial_state(scene, particles, params)
    assert wj.REVERSE.pair_rule and not wj.FORWARD.pair_rule
    with pytest.raises(wj.InvalidInputError, match="differentiation must be"):
        wj.simulate(scene, state, params, 10, differentiation=False)
