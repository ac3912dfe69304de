"""The chapter-4 box: the Table 4.1 preparation (reaches phi, no overlaps beyond the spring's
scale, at rest before the drive), Delta v_y on a constructed flow field, and the energy balance
of a short driven run."""

import math

import numpy as np
import pytest

import wetjax as wj
from wetjax.errors import InvalidInputError

wj.enable_float64()


@pytest.fixture(scope="module")
def prepared():
    return wj.protocols.isochoric_box(0.70, 6.0, seed=1, times=(1.0, 3.0), growth_stages=10)


def test_preparation_reaches_phi_at_rest_without_deep_overlaps(prepared):
    n = wj.protocols.disks_for(0.70, 6.0)
    assert prepared.n == n and n % 2 == 0
    r_small, r_large = 0.5 / 1.2, 0.7 / 1.2  # ratio 1.4, mean diameter 1
    pair = math.pi * (r_small**2 + r_large**2) / 36.0
    assert abs(prepared.area_fraction - 0.70) <= 0.5 * pair  # the nearest even N
    state = prepared.state
    radius = np.asarray(state.radius)
    phi = np.sum(np.pi * radius**2) / 36.0
    assert phi == pytest.approx(prepared.area_fraction, rel=1e-12)
    assert np.sum(np.asarray(state.species) == 0) == n // 2
    assert prepared.max_overlap < 0.01  # the spring's scale: ~1e-3 under load
    assert prepared.max_speed < 1e-3
    assert float(state.time) >= 3.0 - 1e-6
    p = prepared.params
    assert (p.capillary_force, p.drag, p.drive_amplitude) == (1.0, 0.0, 0.0)


def test_delta_vy_on_a_constructed_flow_field():
    """Disks on a lattice with v_y = U cos(2 pi x / L) and no contact: eq. 4.2 gives
    U cos(0) - U cos(pi) = 2U exactly, the bins centred on x = 0 and x = L/2."""
    L, U = 8.0, 0.3
    xs = np.arange(8) * 1.0  # columns at x = 0, 1, ..., 7: bins of width 1 centred on them
    ys = np.arange(4) * 2.0 + 0.5
    pos = np.array([[x, y] for x in xs for y in ys])
    n = len(pos)
    vel = np.stack([np.zeros(n), U * np.cos(2 * np.pi * pos[:, 0] / L)], -1)
    particles = wj.Particles(pos, np.full(n, 0.3), np.zeros(n, int), np.ones(n, bool), vel)
    scene = wj.Scene(wj.PeriodicBox(L))
    params = wj.Params(dt=1e-4)
    avg = wj.Average(("delta_vy", "profile_velocity"), sample_every=1, window=4, blocks=2,
                     bins=wj.Bins(axis=0, centered=True))
    a = wj.run(scene, wj.initial_state(scene, particles, params), params, 4,
               average=avg).averages
    assert a.mean["delta_vy"][0] == pytest.approx(2 * U, rel=1e-6)
    np.testing.assert_allclose(a.mean["profile_velocity"][0, :, 1],
                               U * np.cos(2 * np.pi * xs / L), rtol=1e-6, atol=1e-9)


def test_short_driven_run_balances_its_energy(prepared):
    scene, state = prepared.scene, prepared.state
    params = prepared.params.replace(drive_amplitude=0.02)
    record = wj.Record(("total_energy", "energy_injected", "energy_dissipated"), every=500)
    res = wj.run(scene, state, params, 5000, record)
    e0 = float(wj.observables.total_energy(scene, state, params))
    stored = res["total_energy"] - e0
    books = (res["energy_injected"] - res["energy_dissipated"]) - (
        float(state.books.injected) - float(state.books.dissipated))
    injected = res["energy_injected"][-1] - float(state.books.injected)
    assert injected > 0
    # measured: 3.4e-3 of the injected work after t = 1 at dt = 2e-4, from the start of the
    # drive (bridge formation books nothing: its switch-on error is integration error, and
    # the transient forms many bridges); App. B's 5.4e-4 is for steady states
    assert np.max(np.abs(stored - books)) < 1e-2 * injected


def test_bad_box_input():
    with pytest.raises(InvalidInputError, match="random close packing"):
        wj.protocols.isochoric_box(0.9, 10.0)
    with pytest.raises(InvalidInputError, match="t1 < t2"):
        wj.protocols.isochoric_box(0.7, 10.0, times=(20.0, 10.0))
