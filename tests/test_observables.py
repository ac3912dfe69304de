import numpy as np
import pytest

import wetjax as wj
from wetjax import observables as obs

ALPHA = 1.5


def two_disks(velocity=None, overlap=0.01, bridged=False):
    r = 1.0 - overlap
    p = wj.make_particles([[3.0, 3.0], [3.0 + r, 3.0]], 0.5, velocity=velocity)
    scene = wj.Scene(
        wj.PeriodicBox(8.0), repulsion=wj.Spring(ALPHA), bridges="minimal" if bridged else None
    )
    params = wj.Params(dt=1e-4)
    return scene, wj.initial_state(scene, p, params), params, r


def test_static_stress_of_an_overlapping_pair():
    scene, s, params, r = two_disks()
    force = 1e3 * 0.25 * 0.01**ALPHA
    static = np.asarray(obs.stress_static(scene, s, params))
    np.testing.assert_allclose(
        static, [[r * force / 64.0, 0.0], [0.0, 0.0]], rtol=1e-12, atol=1e-15
    )
    # a bridge pulls: the static stress becomes r (F_rep - f_LB) / A
    scene_w, s_w, params_w, _ = two_disks(bridged=True)
    static_w = np.asarray(obs.stress_static(scene_w, s_w, params_w))
    assert static_w[0, 0] == pytest.approx(r * (force - 1.0) / 64.0, rel=1e-12)


def test_kinetic_stress_temperature_and_energies():
    v = np.array([[0.0, 0.3], [0.0, -0.3]])
    scene, s, params, r = two_disks(velocity=v, overlap=-0.2)
    m = np.pi * 0.25
    np.testing.assert_allclose(
        obs.stress_kinetic(scene, s, params), [[0, 0], [0, 2 * m * 0.09 / 64.0]], atol=1e-15
    )
    assert float(obs.granular_temperature(scene, s, params)) == pytest.approx(0.5 * m * 0.09)
    assert float(obs.kinetic_energy(scene, s, params)) == pytest.approx(m * 0.09)
    assert float(obs.potential_energy(scene, s, params)) == 0.0
    np.testing.assert_allclose(obs.center_of_mass(scene, s, params), [3.0 + r / 2, 3.0])


def test_potential_energy_of_bridged_overlapping_pair():
    scene, s, params, r = two_disks(bridged=True)
    eps = 1e3 * 0.25
    expected = eps * 0.01 ** (ALPHA + 1) / (ALPHA + 1) + 1.0 * (-0.01)
    assert float(obs.potential_energy(scene, s, params)) == pytest.approx(expected, rel=1e-12)
    assert int(obs.bridge_count(scene, s, params)) == 1


def test_profiles_add_up():
    particles, box = wj.configurations.random_box(60, 0.45, seed=7)
    particles = wj.configurations.thermal_velocities(particles, 0.2, seed=8)
    scene = wj.Scene(box, repulsion="hertz", bridges="minimal")
    params = wj.Params(dt=1e-3)
    s = wj.run(scene, wj.initial_state(scene, particles, params), params, 300).state
    nb = obs.profile_bins(scene)
    assert nb == int(box.height)
    phi = np.asarray(obs.profile_area_fraction(scene, s, params))
    bin_area = box.width * box.height / nb
    assert phi[:, 0].sum() * bin_area == pytest.approx(np.sum(np.pi * particles.radius**2))
    np.testing.assert_allclose(phi[:, 0], phi[:, 1] + phi[:, 2])
    vel = np.asarray(obs.profile_velocity(scene, s, params))
    assert vel.shape == (nb, 2)
    st = np.asarray(obs.profile_stress(scene, s, params))
    total = st.sum(axis=0) * bin_area / (box.width * box.height)
    np.testing.assert_allclose(
        total[1], obs.stress_static(scene, s, params), rtol=1e-10, atol=1e-14
    )
    bridges = np.asarray(obs.profile_bridges(scene, s, params))
    assert bridges.shape == (nb,) and np.all(bridges >= 0)
    rupt = np.asarray(obs.profile_ruptures(scene, s, params))
    assert rupt.sum() == 2 * int(s.books.bridges_ruptured)
    assert np.asarray(obs.profile_temperature(scene, s, params)).shape == (nb,)


def test_energy_balance_helper_and_records(gas):
    particles, box = gas
    scene = wj.Scene(
        box,
        repulsion="hertz",
        bridges="minimal",
        drag=True,
    )
    record = wj.Record(("total_energy", "energy_injected", "energy_dissipated", "bridges"),
                       every=500)
    params = wj.Params(dt=5e-4, drag=0.1)
    s0 = wj.initial_state(scene, particles, params)
    e0 = float(obs.total_energy(scene, s0, params))
    res = wj.run(scene, s0, params, 2000, record)
    stored, injected, dissipated, residual = obs.energy_balance(scene, res.state, params, e0)
    assert float(dissipated) > 0
    assert abs(float(residual)) < 1e-3 * float(dissipated)
    assert res["total_energy"].shape == (4,) and res["bridges"].dtype.kind == "i"
