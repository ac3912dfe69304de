import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wetjax as wj
from wetjax import forces

P = wj.Params(stiffness=1e3, energy_scale=1.0, capillary_force=1.0, rupture_separation=0.01)


@pytest.mark.parametrize("alpha", [0.5, 1.0, 1.5, 2.0, 1.3])
def test_spring_hand_values(alpha):
    ri, rj = 0.5, 0.7
    contact = ri + rj
    reduced = ri * rj / contact
    r = jnp.asarray(contact - 0.02)
    f, u = forces.Spring(alpha).pair(r, contact, reduced, P)
    eps = 1e3 * reduced
    assert float(f) == pytest.approx(eps * 0.02**alpha, rel=1e-12)
    assert float(u) == pytest.approx(eps * 0.02 ** (alpha + 1) / (alpha + 1), rel=1e-12)
    f_far, u_far = forces.Spring(alpha).pair(jnp.asarray(contact + 0.01), contact, reduced, P)
    assert float(f_far) == 0.0 and float(u_far) == 0.0


@pytest.mark.parametrize(
    "law",
    [
        forces.Spring(0.5),
        forces.Spring(1.0),
        forces.Spring(1.5),
        forces.Schulz(),
        forces.LennardJones(),
    ],
)
def test_force_is_minus_energy_gradient(law):
    contact, reduced = 1.2, 0.3
    energy = lambda r: law.pair(r, contact, reduced, P)[1]  # noqa: E731
    for r in np.linspace(0.93, 1.04 * law.range_factor, 9) * contact:
        r = jnp.asarray(r)
        f = law.pair(r, contact, reduced, P)[0]
        assert float(f) == pytest.approx(-float(jax.grad(energy)(r)), rel=1e-9, abs=1e-12)


def test_schulz_continuous_at_cutoff_and_hand_value():
    law = forces.Schulz()
    contact = 1.0
    u_in = law.pair(jnp.asarray(1.05 - 1e-12), contact, 0.25, P)[1]
    assert abs(float(u_in)) < 1e-9
    # xi = 1: U = 1, F = 13 + xi0^-13 / (xi0 - 1)
    f, u = law.pair(jnp.asarray(1.0), contact, 0.25, P)
    assert float(u) == pytest.approx(1.0)
    assert float(f) == pytest.approx(13.0 + 1.05**-13 / 0.05)


def test_lennard_jones_shifted_and_minimum():
    law = forces.LennardJones()
    f_min, _ = law.pair(jnp.asarray(2 ** (1 / 6)), 1.0, 0.25, P)
    assert abs(float(f_min)) < 1e-12
    assert abs(float(law.pair(jnp.asarray(2.5 - 1e-12), 1.0, 0.25, P)[1])) < 1e-9


def test_static_power_avoids_general_pow():
    x = jnp.asarray(0.3)
    for e in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0):
        jaxpr = str(jax.make_jaxpr(lambda y, e=e: forces.static_power(y, e))(x))
        assert " pow " not in jaxpr, (e, jaxpr)
        assert float(forces.static_power(x, e)) == pytest.approx(0.3**e, rel=1e-14)
    assert "pow" in str(jax.make_jaxpr(lambda y: forces.static_power(y, 1.3))(x))


def test_minimal_bridge_energy_and_smooth_limit():
    law = forces.MinimalBridge()
    f, u = law.pair(jnp.asarray(0.004), 0.5, 0.5, P)
    assert float(f) == 1.0 and float(u) == pytest.approx(0.004)
    assert float(law.pair(jnp.asarray(0.02), 0.5, 0.5, P)[1]) == pytest.approx(0.01)
    smooth = forces.MinimalBridge(smooth=True)
    p = P.replace(rupture_width=1e-4)
    fs, us = smooth.pair(jnp.asarray(0.004), 0.5, 0.5, p)
    assert float(fs) == pytest.approx(1.0, abs=1e-12) and float(us) == pytest.approx(0.004)
    # smooth force is -dU/ds
    g = jax.grad(lambda s: smooth.pair(s, 0.5, 0.5, p)[1])(jnp.asarray(0.01))
    assert float(g) == pytest.approx(float(smooth.pair(jnp.asarray(0.01), 0.5, 0.5, p)[0]))


def test_soulie_bridge_hand_value_and_energy():
    p = P.replace(
        surface_tension=0.2, soulie_a=-30.0, soulie_b=0.1, soulie_c=0.05, rupture_separation=0.05
    )
    law = forces.SoulieBridge()
    s = jnp.asarray(0.02)
    f, u = law.pair(s, 0.4, 0.6, p)
    expected = math.pi * 0.2 * math.sqrt(0.24) * (math.exp(-30 * 0.02 + 0.1) + 0.05)
    assert float(f) == pytest.approx(expected, rel=1e-12)
    du = jax.grad(lambda x: law.pair(x, 0.4, 0.6, p)[1])(s)
    assert float(du) == pytest.approx(expected, rel=1e-9)


def test_damping_drag_and_body_forces():
    p = P.replace(damping=2.0, drag=0.5, gravity=0.7, tilt=math.radians(30), drive_amplitude=0.1)
    assert float(forces.normal_damping(jnp.asarray(0.3), 1.0, p)) == pytest.approx(-0.6)
    v = jnp.asarray([[1.0, -2.0]])
    np.testing.assert_allclose(forces.background_drag(v, p), [[-0.5, 1.0]])
    pos = jnp.asarray([[0.0, 0.0], [2.5, 1.0]])
    mass = jnp.asarray([2.0, 1.0])
    g = forces.TiltedGravity().force(pos, mass, p, wj.PeriodicBox(10.0))
    np.testing.assert_allclose(g[0], [2 * 0.7 * 0.5, -2 * 0.7 * math.cos(math.radians(30))])
    d = forces.CosineDrive().force(pos, mass, p, wj.PeriodicBox(10.0))
    np.testing.assert_allclose(d, [[0.0, 0.1], [0.0, 0.1 * math.cos(math.pi / 2)]], atol=1e-15)


def test_unknown_law_names():
    with pytest.raises(wj.InvalidInputError, match="unknown repulsion law"):
        wj.Scene(wj.PeriodicBox(10.0), repulsion="hooke")
    with pytest.raises(wj.InvalidInputError, match="unknown bridge law"):
        wj.Scene(wj.PeriodicBox(10.0), bridges="glue")
    with pytest.raises(wj.InvalidInputError, match="unknown body force"):
        wj.Scene(wj.PeriodicBox(10.0), body_forces=("magnetism",))
    with pytest.raises(wj.InvalidInputError, match="alpha"):
        wj.Scene(wj.PeriodicBox(10.0), repulsion=wj.Spring(float("nan")))


def test_regularised_onset_spring_is_continuous_with_finite_stiffness():
    import jax
    import jax.numpy as jnp

    law = wj.forces.repulsion_law("nonlinear_spring_smooth")
    plain = wj.forces.Spring(0.5)
    p = wj.Params(stiffness=1e3)
    d0 = law.onset

    def f(delta, which=law):
        return which.pair(1.0 - delta, jnp.asarray(1.0), jnp.asarray(0.25), p)

    for d in (0.5 * d0, d0, 2 * d0, 1e-3):
        force, energy = f(jnp.asarray(d))
        if d >= d0:  # identical to the power law above the onset (force), energy shifted
            np.testing.assert_allclose(force, f(jnp.asarray(d), plain)[0], rtol=1e-12)
    below, above = f(jnp.asarray(d0 * (1 - 1e-9))), f(jnp.asarray(d0 * (1 + 1e-9)))
    np.testing.assert_allclose(below[0], above[0], rtol=1e-8)
    np.testing.assert_allclose(below[1], above[1], rtol=1e-7)
    # energy is the integral of the force
    grad_u = jax.grad(lambda d: f(d)[1])
    for d in (0.3 * d0, 3 * d0):
        np.testing.assert_allclose(grad_u(jnp.asarray(d)), f(jnp.asarray(d))[0], rtol=1e-9)
    # finite stiffness at contact, where the plain alpha = 0.5 law's diverges
    k = jax.grad(lambda d: f(d)[0])(jnp.asarray(1e-12))
    assert np.isfinite(k) and k == pytest.approx(250.0 * d0 ** -0.5)
    assert jax.grad(lambda d: f(d, plain)[0])(jnp.asarray(1e-16)) > 1e3 * k
