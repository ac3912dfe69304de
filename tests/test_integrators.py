import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wetjax import integrators

OMEGA = 1.0


def oscillator(r, v):
    return -(OMEGA**2) * r


def gear_error(dt, t_end=10.0):
    r0 = jnp.asarray([[1.0, 0.0]])
    v0 = jnp.asarray([[0.0, 1.0]])
    d = integrators.gear_initial_derivatives(oscillator, r0, v0)
    n = int(round(t_end / dt))

    def body(d, _):
        p = integrators.gear_predict(d, dt)
        return integrators.gear_correct(p, oscillator(p[0], p[1]), dt), None

    d, _ = jax.lax.scan(body, d, None, length=n)
    exact = jnp.asarray([[math.cos(t_end), math.sin(t_end)]])
    return float(jnp.max(jnp.abs(d[0] - exact)))


def test_gear_coefficients_table_1_4():
    assert integrators.GEAR5_COEFFICIENTS == (19 / 120, 3 / 4, 1, 1 / 2, 1 / 12)
    assert integrators.taylor_coefficient(4, 0.1) == pytest.approx(0.1**4 / 24)


def test_gear_initial_derivatives_from_dynamics():
    r0 = jnp.asarray([[1.0, 0.0]])
    v0 = jnp.asarray([[0.0, 1.0]])
    d = integrators.gear_initial_derivatives(oscillator, r0, v0)
    np.testing.assert_allclose(d[2], -r0)
    np.testing.assert_allclose(d[3], -v0)  # jerk = -omega^2 v
    np.testing.assert_allclose(d[4], r0)  # snap = omega^4 r


def test_gear_measured_order_on_harmonic_oscillator():
    dts = [0.04, 0.02, 0.01]
    errors = [gear_error(dt) for dt in dts]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    # the 5-value Gear corrector for 2nd-order ODEs is globally 4th order in r on smooth problems
    assert min(orders) > 3.5, (errors, orders)


def amplitude_after(omega_dt, steps):
    r0 = jnp.asarray([[1.0, 0.0]])
    v0 = jnp.asarray([[0.0, 1.0]])
    d = integrators.gear_initial_derivatives(oscillator, r0, v0)

    def body(d, _):
        p = integrators.gear_predict(d, omega_dt)
        return integrators.gear_correct(p, oscillator(p[0], p[1]), omega_dt), None

    d, _ = jax.lax.scan(body, d, None, length=steps)
    return float(jnp.sqrt((jnp.sum(d[0] ** 2) + jnp.sum(d[1] ** 2)) / 2))


def test_gear_stability_limit_backs_the_guard():
    from wetjax.model.stability import MAX_OMEGA_DT

    # at the guard's limit an enduring contact's oscillation grows < 1% in 2000 steps ...
    assert amplitude_after(MAX_OMEGA_DT, 2000) < 1.01
    # ... at three times the limit it more than doubles
    assert amplitude_after(3 * MAX_OMEGA_DT, 2000) > 2.0


def test_verlet_second_order():
    def verlet_error(dt):
        d = jnp.stack(
            [jnp.asarray([[1.0, 0.0]]), jnp.asarray([[0.0, 1.0]]), jnp.asarray([[-1.0, 0.0]])]
        )
        for _ in range(int(round(10 / dt))):
            p = integrators.verlet_drift(d, dt)
            d = integrators.verlet_kick(p, oscillator(p[0], p[1]), dt)
        return float(jnp.max(jnp.abs(d[0] - jnp.asarray([[math.cos(10), math.sin(10)]]))))

    e1, e2 = verlet_error(0.02), verlet_error(0.01)
    assert math.log2(e1 / e2) == pytest.approx(2.0, abs=0.2)


@pytest.mark.parametrize("overlap", [1e-10, 3e-11, 1e-11])
def test_gear_start_is_cold_at_contacts_within_a_step_of_onset(overlap):
    """Two dry disks separating at relative speed 1 from a tiny overlap (alpha = 0.5, whose
    c ~ delta^-1.5 is huge there but describes the law only over ~delta): the run stays on free
    flight (the hot start ended 2.9e-2 off after 100 steps at 1e-10, and was refused as unstable
    at 1e-11)."""
    import wetjax as wj

    scene = wj.Scene(wj.PeriodicBox(10.0), repulsion="nonlinear_spring")
    d = 1.0 - overlap
    p = wj.make_particles([[4.0, 5.0], [4.0 + d, 5.0]], 0.5,
                          velocity=[[-0.5, 0.0], [0.5, 0.0]])
    params = wj.Params(dt=1e-4)
    state = wj.initial_state(scene, p, params)
    assert np.all(np.asarray(state.derivatives[3:]) == 0.0)
    final = wj.run(scene, state, params, 100).state
    free = np.array([[4.0 - 0.005, 5.0], [4.0 + d + 0.005, 5.0]])
    assert np.max(np.abs(np.asarray(final.position) - free)) < 1e-8


def test_gear_start_keeps_the_higher_derivatives_of_contacts_well_inside():
    """A pair pressed together by 1e-2 and approaching slowly keeps b and c from the dynamics
    (Gear-5's order depends on them), and the round-off overlaps of a built-in pile get none."""
    import math

    import wetjax as wj

    scene = wj.Scene(wj.PeriodicBox(10.0), repulsion="hertz")
    p = wj.make_particles([[4.0, 5.0], [4.99, 5.0]], 0.5, velocity=[[0.1, 0.0], [-0.1, 0.0]])
    state = wj.initial_state(scene, p, wj.Params(dt=1e-4))
    assert np.all(np.abs(np.asarray(state.derivatives[3])[:, 0]) > 0)
    for gap in (0.0, 0.2):  # round-off overlaps of ~1e-16 (hyperstatic / wide-gap piles)
        particles, channel = wj.configurations.regular_pile(3, gap=gap)
        pile = wj.Scene(channel, body_forces="gravity")
        st = wj.initial_state(pile, particles,
                              wj.Params(dt=2e-4, gravity=1.0, tilt=math.radians(80)))
        assert float(np.max(np.abs(np.asarray(st.derivatives[4])))) < 1.0  # was 7.4e9
