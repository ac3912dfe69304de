import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wetjax as wj

# one mobile disk bridged to an immobile one, pulled away by gravity (tilt 88 deg: nearly +x)
# and sideways by the cosine drive, with drag. The pull (m g = 0.86) is below f_LB, so the disk
# settles pressed into its support; its position depends smoothly on g, theta, F0, f_LB and,
# through the tail of the smoothed bridge force, weakly on S_c.
SCENE = wj.Scene(
    wj.PeriodicBox(6.0),
    repulsion="hertz",
    bridges="minimal_smooth",
    drag=True,
    body_forces=("gravity", "cosine_drive"),
)
COM = ("center_of_mass",)
PARTICLES = wj.make_particles([[2.0, 3.0], [3.0, 3.0]], 0.5, mobile=[False, True])
BASE = wj.Params(
    dt=1e-3,
    gravity=1.1,
    tilt=float(np.radians(88.0)),
    rupture_separation=0.01,
    rupture_width=2e-3,
    drag=1.0,
    drive_amplitude=0.05,
    capillary_force=1.0,
)
NAMES = ("gravity", "tilt", "rupture_separation", "drive_amplitude", "capillary_force")
STATE = wj.initial_state(SCENE, PARTICLES, BASE, max_rupture_separation=0.05)


def outcome(values):
    params = BASE.replace(**dict(zip(NAMES, values, strict=True)))
    final, records = wj.simulate(SCENE, STATE, params, 2000, wj.Record(COM, every=100))
    com = records["center_of_mass"]
    return com[-1, 0] + 3.0 * com[-1, 1]


def test_gradient_matches_central_finite_differences():
    x0 = jnp.asarray([getattr(BASE, n) for n in NAMES])
    f = jax.jit(outcome)
    grad = np.asarray(jax.jit(jax.grad(outcome))(x0))
    assert np.all(np.isfinite(grad))
    for k, name in enumerate(NAMES):
        h = 1e-6 * max(1.0, abs(float(x0[k])))
        e = jnp.zeros_like(x0).at[k].set(h)
        fd = (float(f(x0 + e)) - float(f(x0 - e))) / (2 * h)
        assert grad[k] == pytest.approx(fd, rel=1e-4, abs=1e-7), name
    # the physics: a pull below f_LB leaves the disk pressed into its support; a stronger bridge
    # presses it deeper (x falls)
    assert grad[NAMES.index("capillary_force")] < 0


def test_simulate_matches_run():
    state = wj.initial_state(SCENE, PARTICLES, BASE)
    final, records = wj.simulate(SCENE, state, BASE, 600, wj.Record(COM, every=200))
    res = wj.run(SCENE, state, BASE, 600, wj.Record(COM, every=200))
    np.testing.assert_allclose(records["center_of_mass"], res["center_of_mass"], rtol=1e-12)
    wj.check_run(final)
