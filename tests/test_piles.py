import math

import numpy as np
import pytest

import wetjax as wj
from wetjax import configurations as scenes
from wetjax import theory, yielding


def contact_numbers(particles, channel, tol=1e-9):
    pos = np.asarray(particles.position)
    d = np.asarray(channel.displacement(pos[:, None], pos[None]))
    r = np.sqrt((d**2).sum(-1))
    np.fill_diagonal(r, np.inf)
    touching = r <= (particles.radius[:, None] + particles.radius[None]) + tol
    return touching.sum(1)


def test_theory_hand_values():
    assert math.degrees(theory.critical_angle(0.5, 0.125)) == pytest.approx(34.2289, abs=1e-3)
    assert math.degrees(theory.critical_angle(0.5, 0.0)) == pytest.approx(30.0)
    tc = theory.critical_angle(0.5, 0.125)
    m = math.pi / 4
    g = theory.critical_gravity(2, math.radians(70), tc, m)
    assert g == pytest.approx(math.sin(2 * tc) / (2 * m * math.sin(math.radians(70) - tc)))
    assert theory.normalized_threshold(g, math.radians(70), tc, m) == pytest.approx(0.5)
    assert theory.critical_gravity(1, tc - 0.01, tc, m) == math.inf
    f1, f2 = theory.dry_support_forces(m, 1.0, tc, tc)
    assert f2 == pytest.approx(0.0, abs=1e-12) and f1 == pytest.approx(m)


def test_pile_builders_make_the_contacts_they_claim():
    iso, ch = scenes.regular_pile(4)
    z = contact_numbers(iso, ch)
    y = np.asarray(iso.position)[:, 1]
    levels = np.unique(np.round(y, 9))
    bulk = np.isin(np.round(y, 9), levels[1:-1])
    assert np.all(z[bulk] == 4)
    assert ch.width == pytest.approx(18.0) and iso.n == 5 * 16
    hyper, ch = scenes.regular_pile(4, gap=0.0)
    z = contact_numbers(hyper, ch)
    y = np.asarray(hyper.position)[:, 1]
    levels = np.unique(np.round(y, 9))
    bulk = np.isin(np.round(y, 9), levels[1:-1])
    assert np.all(z[bulk] == 6)
    # height disorder: 6 layers + 7th with two holes + 8th of one disk (Fig. 2.9)
    dis, _ = scenes.regular_pile(7, holes=[(7, 3), (7, 11)], extra_disks=[5])
    assert dis.n == 16 * 8 - 2 + 1 and int((~dis.mobile).sum()) == 16


def one_layer():
    particles, channel = scenes.regular_pile(1)
    scene = wj.Scene(channel, bridges="minimal", drag=True, body_forces="gravity")
    return particles, scene


def one_layer_around_g_c():
    """The one-layer pile at 70 deg with gravity 0.9 and 1.1 x its eq. 2.6 threshold."""
    particles, scene = one_layer()
    tilt = math.radians(70.0)
    tc = theory.critical_angle(0.5, 0.125)
    g_c = theory.critical_gravity(1, tilt, tc, math.pi / 4)
    params = wj.Params(dt=1e-3, drag=0.5, tilt=tilt, rupture_separation=0.01,
                       gravity=np.array([0.9 * g_c, 1.1 * g_c]))
    return particles, scene, params


def test_one_layer_pile_holds_below_and_yields_above_g_c():
    particles, scene, params = one_layer_around_g_c()
    res = yielding.yields(scene, particles, params, t_end=6.0)
    assert res.yielded.tolist() == [False, True]
    # the two criteria agree: the holding pile keeps its floor bridges, the failing one lost them
    assert res.floor_bridges_end[0] == res.floor_bridges_start[0] == 32
    assert res.floor_bridges_end[1] < res.floor_bridges_start[1] // 2


def test_observed_yields_reads_one_run_at_several_times():
    """observed_yields(times) is yields() at each time from one run: without retirement its last
    reading equals yields(t_end = max(times)) to round-off (the chunks are cut elsewhere), and a
    yielding pile has run further later."""
    particles, scene, params = one_layer_around_g_c()
    readings = []
    seen = yielding.observed_yields(scene, particles, params, [6.0, 1.0], retire=math.inf,
                                    on_reading=lambda t, d: readings.append((t, d.copy())))
    once = yielding.yields(scene, particles, params, t_end=6.0, retire=math.inf)
    assert seen.times.tolist() == [1.0, 6.0] == [t for t, _ in readings]
    np.testing.assert_array_equal(np.stack([d for _, d in readings]), seen.displacement)
    np.testing.assert_allclose(seen.displacement[-1], once.displacement, rtol=1e-11, atol=1e-13)
    assert seen.yielded[-1].tolist() == once.yielded.tolist() == [False, True]
    assert seen.displacement[1, 1] > seen.displacement[0, 1] > 0
    with pytest.raises(wj.InvalidInputError, match="positive"):
        yielding.observed_yields(scene, particles, params, [0.0, 1.0])
    with pytest.raises(wj.InvalidInputError, match="retire must exceed"):
        yielding.yields(scene, particles, params, t_end=1.0, retire=0.5)


@pytest.mark.parametrize("drop", [False, True])
def test_a_runaway_replica_leaves_the_batch_and_the_others_are_unchanged(drop, monkeypatch):
    """The yielding replica passes twice the runaway length and is parked (``drop``: then it
    also leaves the batch, which here needs half the batch parked and any steps left): it is
    reported yielded with its displacement then (beyond 1.0, below where it would have run by
    the end); the holding replica ends where it ends in the full batch to round-off."""
    monkeypatch.setattr(yielding, "DROP_MIN_STEPS", 0 if drop else 10**9)
    particles, scene, params = one_layer_around_g_c()
    full = yielding.yields(scene, particles, params, t_end=6.0, retire=math.inf)
    part = yielding.yields(scene, particles, params, t_end=6.0)
    assert part.yielded.tolist() == full.yielded.tolist() == [False, True]
    assert 1.0 < part.displacement[1] < full.displacement[1]
    assert part.floor_bridges_end[0] == full.floor_bridges_end[0] == 32
    assert part.floor_bridges_end[1] < part.floor_bridges_start[1] // 2
    assert part.displacement[0] == pytest.approx(full.displacement[0], rel=1e-6, abs=1e-9)
    if drop:
        return
    seen = yielding.observed_yields(scene, particles, params, [1.0, 3.0, 6.0])
    assert seen.yielded.tolist() == [[False, False], [False, True], [False, True]]
    # after it left, the runaway keeps the displacement it had then
    assert seen.displacement[2, 1] == seen.displacement[1, 1] > 1.0


def test_batched_threshold_search_equals_one_by_one():
    particles, scene = one_layer()
    tc = theory.critical_angle(0.5, 0.125)
    tilts = np.radians([60.0, 80.0])
    g_th = [theory.critical_gravity(1, t, tc, math.pi / 4) for t in tilts]
    params = wj.Params(dt=1e-3, drag=0.5, tilt=tilts, rupture_separation=0.01)
    kw = dict(t_end=4.0, tolerance=0.1, points=2)
    both = yielding.bisect_thresholds(scene, particles, params, "gravity",
                                      [0.7 * g for g in g_th], [1.3 * g for g in g_th], **kw)
    for k in range(2):
        one = yielding.bisect_threshold(scene, particles, params.replace(tilt=float(tilts[k])),
                                        "gravity", 0.7 * g_th[k], 1.3 * g_th[k], **kw)
        assert one.value == both[k].value and one.runs == both[k].runs
        assert one.low < g_th[k] * 1.05 and one.high > g_th[k] * 0.95


def test_sedimented_bidisperse_pile_protocol():
    trace = []  # Fig. 2.13's trace: the centre of mass stage by stage
    particles, channel = wj.protocols.sedimented_pile(
        30, width=9.0, seed=1, times=(2.0, 12.0, 16.0), dt=5e-4, trace=trace
    )
    mobile = np.asarray(particles.mobile)
    assert 3 <= int((~mobile).sum()) <= 12  # the disks that touch the floor are now the floor
    y = np.asarray(particles.position)[:, 1]
    assert y[~mobile].max() < y[mobile].max()
    assert np.sum(particles.species == 0) == np.sum(particles.species == 1) == 15
    # it is a valid pile: a dry scene accepts it and it rests under weak untilted gravity
    scene = wj.Scene(channel, body_forces="gravity", drag=True)
    res = yielding.yields(scene, particles, wj.Params(dt=5e-4, gravity=0.3, drag=0.5), t_end=1.0)
    assert not res.yielded[0]
    names = [name for name, _ in trace]
    assert names[:3] == ["equilibration", "sedimentation", "bridges"]
    assert set(names[3:]) <= {"rest"}
    t = np.concatenate([r["time"] for _, r in trace])
    com = np.concatenate([r["center_of_mass"] for _, r in trace])
    assert np.all(np.diff(t) > 0) and t[-1] >= 16.0 and com.shape == (t.size, 2)
    assert com[-1, 1] < com[0, 1] - 1.0  # the column has settled


def test_gradient_threshold_lands_on_the_bisection_threshold():
    """Safeguarded Newton on the smooth criterion (jax.grad through the run) finds the same
    threshold as bisection. Hertz contacts: the alpha = 0.5 spring's tangent dynamics blows up
    at contact onset."""
    particles, channel = scenes.regular_pile(1, per_layer=4)
    scene = wj.Scene(channel, repulsion="hertz", bridges="minimal_smooth", drag=True,
                     body_forces="gravity")
    tilt = math.radians(70.0)
    g_th = theory.critical_gravity(1, tilt, theory.critical_angle(0.5, 0.125), math.pi / 4)
    params = wj.Params(dt=5e-4, drag=0.5, tilt=tilt, rupture_separation=0.01,
                       rupture_width=1e-3, gravity=g_th)
    kw = dict(t_end=3.0)
    bis = yielding.bisect_threshold(scene, particles, params, "gravity", 0.4 * g_th,
                                    1.4 * g_th, tolerance=0.02, points=3, **kw)
    grad = yielding.gradient_threshold(scene, particles, params, "gravity", g_th,
                                       bracket=(0.4 * g_th, 1.4 * g_th), tolerance=0.02,
                                       sensitivity_to=("rupture_separation",), **kw)
    assert grad.value == pytest.approx(bis.value, rel=0.03)
    assert np.isfinite(grad.sensitivities["rupture_separation"])


def test_a_ramp_scanned_over_its_stages_equals_the_stages_run_one_by_one():
    """The gradient threshold's loading runs equal-length stages as one lax.scan over their
    stacked parameters (yielding._simulate_plan): the same final state and records as
    simulating the stages one after the other, in their order, and a gradient through the scan
    that central differences confirm."""
    particles, channel = scenes.regular_pile(1, per_layer=4)
    scene = wj.Scene(channel, repulsion="hertz", bridges="minimal_smooth", drag=True,
                     body_forces="gravity")
    params = wj.Params(dt=5e-4, drag=0.5, tilt=math.radians(60.0), rupture_separation=0.01,
                       rupture_width=1e-3, gravity=1.5)
    state = wj.initial_state(scene, particles, params)
    load = yielding.Loading(settle_time=0.05, ramp_time=0.15, ramp_stages=3)

    def interval(steps):
        return wj.Record(("center_of_mass",), every=steps)

    def scanned(g):
        stages = load.stages(params.replace(gravity=g), 5e-4, 0.05)
        s, rec = yielding._simulate_plan(scene, state, stages, interval)
        return rec["center_of_mass"][-1, 0], s

    def one_by_one(g):
        s = state
        for steps, p in load.stages(params.replace(gravity=g), 5e-4, 0.05):
            s, rec = wj.simulate(scene, s, p, steps, interval(steps))
        return rec["center_of_mass"][-1, 0], s

    (x_scan, s_scan), (x_one, s_one) = scanned(1.5), one_by_one(1.5)
    assert int(s_scan.step) == int(s_one.step) == 500  # 3 x 100 (one scan), 200
    np.testing.assert_allclose(np.asarray(s_scan.position), np.asarray(s_one.position),
                               rtol=0, atol=1e-13)
    assert float(x_scan) == pytest.approx(float(x_one), abs=1e-13)
    # reverse mode through the scan: jax.grad against central differences (one compiled
    # forward program at g +- h; the displacement is smooth with Hertz and the smooth bridge)
    import jax

    forward = jax.jit(lambda g: scanned(g)[0])
    h = 1e-4
    fd = (float(forward(1.5 + h)) - float(forward(1.5 - h))) / (2 * h)
    grad = float(jax.grad(lambda g: scanned(g)[0])(1.5))
    assert fd != 0.0 and grad == pytest.approx(fd, rel=1e-5)


def test_loading_stages_settle_ramp_and_hold():
    load = yielding.Loading(settle_time=1.0, ramp_time=0.4, ramp_stages=4, settle_drag=0.7)
    params = wj.Params(dt=1e-2, drag=0.0, tilt=np.array([0.4, 0.8]))
    stages = load.stages(params, 1e-2, hold_time=2.0)
    steps = [n for n, _ in stages]
    assert steps == [100, 10, 10, 10, 210]  # settle, 3 ramp steps, last ramp step + hold
    np.testing.assert_allclose(np.asarray(stages[0][1].tilt), 0.0)
    np.testing.assert_allclose(np.asarray(stages[0][1].drag), 0.7)
    np.testing.assert_allclose(np.asarray(stages[2][1].tilt), [0.2, 0.4])
    np.testing.assert_allclose(np.asarray(stages[-1][1].tilt), [0.4, 0.8])
    assert [n for n, _ in yielding.SUDDEN.stages(params, 1e-2, 2.0)] == [200]
    # gravity raised in steps during the first half of the settling
    soft = load._replace(settle_ramp_stages=5)
    stages = soft.stages(params.replace(gravity=2.0), 1e-2, hold_time=2.0)
    assert soft.settle_count() == 6 and [n for n, _ in stages[:6]] == [10] * 5 + [50]
    np.testing.assert_allclose([float(p.gravity) for _, p in stages[:6]],
                               [0.4, 0.8, 1.2, 1.6, 2.0, 2.0])
    np.testing.assert_allclose(np.asarray(stages[0][1].tilt), 0.0)


def test_quasi_static_loading_removes_the_sudden_overshoot():
    """Undamped 3-layer pile near theta_c (50 deg): gravity switched on tilted at t = 0
    overshoots and yields at 0.93 g_c; settled untilted and tilted in steps, the pile holds
    there and yields just above g_c (eq. 2.6)."""
    particles, channel = scenes.regular_pile(3)
    scene = wj.Scene(channel, bridges="minimal", drag=True, body_forces="gravity")
    tilt = math.radians(50.0)
    g_c = theory.critical_gravity(3, tilt, theory.critical_angle(0.5, 0.125), math.pi / 4)
    params = wj.Params(dt=1e-3, drag=0.0, tilt=np.full(2, tilt), rupture_separation=0.01,
                       gravity=np.array([0.93, 1.03]) * g_c)
    ramp = yielding.Loading(settle_time=4.0, ramp_time=2.0, ramp_stages=10)
    quasi = yielding.yields(scene, particles, params, t_end=5.0, loading=ramp)
    assert quasi.yielded.tolist() == [False, True]
    sudden = yielding.yields(scene, particles, params, t_end=8.0)
    assert sudden.yielded.tolist() == [True, True]


def test_grid_brackets_read_thresholds_off_a_grid():
    grid = [2.0, 4.0, 6.0, 8.0]
    rows = [[False, False, True, True], [True, True, True, True], [False] * 4,
            [False, True, False, True]]
    b = yielding.grid_brackets(grid, rows)
    assert b[0] == yielding.GridBracket(4.0, 6.0, True)
    assert b[1] == yielding.GridBracket(None, 2.0, True)  # below the grid
    assert b[2] == yielding.GridBracket(8.0, None, True)  # above the grid
    assert b[3] == yielding.GridBracket(2.0, 4.0, False)  # held again at 6 deg
    with pytest.raises(wj.InvalidInputError, match="increasing"):
        yielding.grid_brackets([2.0, 1.0], [[True, True]])
