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


def test_drive_ensemble_and_loop_classify_rest_and_strong_drive(prepared):
    """Switched on from rest, F0 = 0 stays at rest (solid, Delta v_y ~ 0) and a drive of
    0.15 (about 30 F_c L / L for this 6 x 6 box) flows; the loop from F0 = 0 (solid at once)
    steps up to 0.15 and brackets the fluidization there."""
    from wetjax import driven_box as box

    dt = float(prepared.params.dt)
    avg = box.box_average(dt, 0.5, sample_time=0.01)
    t2 = float(prepared.state.time)
    ens = box.drive_ensemble([prepared], [0.0, 0.15], 3.0, avg, t_from=t2 + 0.5)
    assert ens.averages.windows == 6 and ens.averages.batched
    # f_LB = 1 switched on pulls the bridged pairs together a little: no flow
    assert abs(ens.delta_vy[0]) < 1e-2 and not ens.fluid[0]
    assert ens.delta_vy[1] > 0.1 and ens.fluid[1]
    # the cosine drive's net force on a finite sample is the rigid-body acceleration
    acc = ens.averages.mean["body_acceleration"][1, :, 1]
    assert np.all(np.isfinite(acc)) and np.any(acc != 0)
    assert box.solidification_bracket(ens.amplitude, ens.fluid) == (0.0, 0.15)
    loop = box.hysteresis_loop(prepared.scene, prepared.state, prepared.params, [0.0],
                               box.steps_for(1.0, dt, avg.window), avg, up_step=0.15,
                               up_plateaus=2)
    assert loop.solidify == [box.Bracket(0.0, 0.0)]
    assert loop.up is not None and len(loop.up.values) == 1  # stopped at the first fluid one
    assert loop.fluidize == [box.Bracket(0.0, 0.15)]


def test_brackets_power_law_and_books():
    from wetjax import driven_box as box

    amp = np.array([1, 2, 3, 4, 5, 1, 2, 3, 4, 5], float)
    fluid = np.array([0, 0, 1, 1, 1, 0, 0, 0, 1, 1], bool)  # seed 1 freezes at 3 as well
    assert box.solidification_bracket(amp, fluid) == (2.0, 4.0)
    with pytest.raises(InvalidInputError, match="bracket"):
        box.solidification_bracket(amp, np.ones_like(fluid))
    # a power law with 3 % noise: the fitted exponent within its error of the truth
    rng = np.random.default_rng(0)
    x = np.logspace(-5, 0, 11)
    y = 9.24 * x**0.64 * (1 + 0.03 * rng.standard_normal(x.size))
    fit = box.power_law(x, y, 0.03 * y)
    assert abs(fit.exponent - 0.64) < 3 * fit.exponent_error < 0.02
    assert abs(fit.prefactor - 9.24) < 3 * fit.prefactor_error
    # Table 4.3's fit in 1/L: F = 0.15 / L exactly gives its slope and no intercept; a
    # threshold with F L falling with L (F = 0.3 / L - 0.005) shows its intercept
    sizes = np.array([18.0, 18.0, 24.0, 30.0])
    exact = box.inverse_size_fit(sizes, 0.15 / sizes, 0.04 * 0.15 / sizes)
    assert exact.slope == pytest.approx(0.15) and exact.chi2_per_dof < 1e-20
    assert exact.slope_unweighted == pytest.approx(0.15)
    assert exact.intercept == pytest.approx(0.0, abs=1e-12) and exact.sizes == 3
    falling = box.inverse_size_fit(sizes, 0.3 / sizes - 0.005, np.full(4, 2e-4))
    assert falling.intercept == pytest.approx(-0.005) and falling.slope_free == pytest.approx(0.3)
    assert falling.chi2_per_dof > 10 and falling.slope < 0.3  # through the origin: a poor fit
    with pytest.raises(InvalidInputError, match="1/L"):
        box.inverse_size_fit([18.0, 18.0], [0.01, 0.011], [1e-3, 1e-3])
    # the books: exact conservation gives 0, a leak of 1 % of the injected work gives 0.01
    t = np.arange(10.0)
    w_in, w_out = 2.0 * t, 1.5 * t
    e = 5.0 + w_in - w_out
    rec = {"time": t, "total_energy": e, "energy_injected": w_in, "energy_dissipated": w_out}
    assert box.books_residual(rec, 2.0) == pytest.approx(0.0, abs=1e-15)
    leak = dict(rec, total_energy=e - 0.01 * (w_in - w_in[2]))
    assert box.books_residual(leak, 2.0) == pytest.approx(0.01)


def test_seed_spread_places_a_reference_in_the_seeds_log_normal_spread():
    box = wj.driven_box
    values = np.exp([0.0, 0.5, 1.0, 1.5, 2.0])  # ln F: mean 1, sample sd 0.7906
    s = box.seed_spread(values, math.exp(1.0))
    assert s.n == 5 and abs(s.mean_log - 1.0) < 1e-12 and abs(s.sd_log - 0.790569) < 1e-6
    assert abs(s.z) < 1e-12 and abs(s.p_below - 0.5) < 1e-9 and s.at_or_below == 3
    # a reference 2.132 predictive scales below the mean: Student-t (4 dof) 5 % point
    low = math.exp(1.0 - 2.132 * 0.790569 * math.sqrt(1.2))
    s = box.seed_spread(values, low)
    assert abs(s.p_below - 0.05) < 2e-4 and s.at_or_below == 0 and s.z < -2.3
    with pytest.raises(wj.InvalidInputError, match=">= 3"):
        box.seed_spread([1.0, 2.0], 1.0)
    with pytest.raises(wj.InvalidInputError, match="positive"):
        box.seed_spread([1.0, 2.0, 3.0], -1.0)


def test_by_local_stress_classes_bins_by_the_solid_stress_profile():
    box = wj.driven_box
    x = np.arange(12) + 0.5  # L = 12: |sin| of the bin centres
    values = np.abs(np.sin(2 * np.pi * x / 12))
    c = box.by_local_stress(x, 12.0, values, np.full(12, 0.1))
    assert c.bins.sum() == 12 and c.bins.tolist() == [4, 0, 8]
    assert np.isnan(c.mean[1]) and abs(c.mean[0] - np.sin(np.pi / 12)) < 1e-12
    assert abs(c.error[2] - 0.1 / math.sqrt(8)) < 1e-12
    # the same profile at twice the size gives the same class means
    x2 = np.arange(24) + 0.5
    c2 = box.by_local_stress(x2, 24.0, np.abs(np.sin(2 * np.pi * x2 / 24)))
    assert abs(c2.mean[2] - c.mean[2]) < 0.1  # (bins resolve the sine more finely)
    with pytest.raises(wj.InvalidInputError, match="bins"):
        box.by_local_stress(x, 12.0, values[:5])
