"""Quasi-static thresholds (wetjax.statics): regular piles against eq. 2.6, and the implicit
S_c-derivative of a wet bidisperse pile against finite differences of its thresholds."""

import math
import os

import numpy as np
import pytest
from conftest import run_bound

import wetjax as wj
from wetjax import configurations as scenes
from wetjax import statics, theory


def test_bad_input_is_refused_before_compiling():
    particles, channel = scenes.regular_pile(1)
    params = wj.Params(tilt=math.radians(70))
    cases = [
        (wj.Scene(channel, repulsion="hertz", bridges="minimal_smooth"), {}, "exact minimal"),
        (wj.Scene(channel, repulsion="nonlinear_spring", bridges="minimal"), {}, "onset"),
        (wj.Scene(channel, repulsion="hertz", bridges="minimal"), {"load": "drag"}, "load"),
        (wj.Scene(channel, repulsion="hertz", bridges="minimal"), {"growth": 1.0}, "growth"),
        (wj.Scene(channel, repulsion="hertz", bridges="minimal"), {"tolerance": float("nan")},
         "tolerance"),
    ]
    for scene, extra, words in cases:
        kwargs = {"start": 1.0, **extra}
        with pytest.raises(wj.InvalidInputError, match=words):
            statics.quasistatic_threshold(scene, particles, params, **kwargs)
    scene = wj.Scene(channel, repulsion="hertz", bridges="minimal")
    with pytest.raises(wj.InvalidInputError, match="start"):
        statics.quasistatic_threshold(scene, particles, params, start=-1.0)
    # the minimiser's numerics travel as one checked object
    for bad, words in [({"force_tolerance": 0.0}, "force_tolerance"),
                       ({"skin": float("inf")}, "skin"),
                       ({"max_iterations": 10.5}, "max_iterations"),
                       ({"newton_steps": True}, "newton_steps")]:
        with pytest.raises(wj.InvalidInputError, match=words):
            statics.Minimiser(**bad)
    with pytest.raises(wj.InvalidInputError, match="statics.Minimiser"):
        statics.quasistatic_threshold(scene, particles, params, start=1.0,
                                      minimiser={"force_tolerance": 1e-9})


def test_regular_pile_threshold_is_a_fold_on_the_force_balance_line():
    particles, channel = scenes.regular_pile(1)
    scene = wj.Scene(channel, repulsion="hertz", bridges="minimal", body_forces="gravity")
    tilt = math.radians(70)
    g_theory = theory.critical_gravity(1, tilt, theory.critical_angle(0.5, 0.125), math.pi / 4)
    found = statics.quasistatic_threshold(
        scene, particles, wj.Params(tilt=tilt, rupture_separation=0.05), start=0.5 * g_theory,
        tolerance=1e-3)
    assert found.low < found.value < found.high
    assert abs(found.value / g_theory - 1) < 0.03
    # the branch ends by loss of stability, where S_c does not enter: dg_c/dS_c = 0 (Fig. 2.12)
    assert found.mechanism == "fold" and found.dload_dSc == 0.0
    stable = [load for load, holds in found.history if holds]
    failed = [load for load, holds in found.history if not holds]
    assert max(stable) == found.low and min(failed) == found.high


# A 60-disk bidisperse pile of protocols.sedimented_pile(60, seed=4, width=9.0,
# times=(2.0, 12.0, 20.0)), stored: the sedimentation is chaotic, so any floating-point change of
# the dynamics (a different fusion of the integrator) gives another pile, on which the S_c with a
# rupture-type threshold and the agreement with plain bisection below differ. The statics are
# tested on this fixed pile; the protocol itself in tests/test_piles.py.
PILE = os.path.join(os.path.dirname(__file__), "data", "sedimented_pile_60_seed4.npz")


def stored_pile():
    data = np.load(PILE)
    particles = wj.Particles(data["position"], data["radius"], data["species"], data["mobile"],
                             None)
    return particles, wj.Channel(float(data["width"]), cell_height=float(data["cell_height"]))


@run_bound
def test_implicit_derivative_of_a_wet_bidisperse_threshold_matches_finite_differences():
    particles, channel = stored_pile()
    scene = wj.Scene(channel, repulsion="nonlinear_spring_smooth", bridges="minimal",
                     body_forces="gravity")

    def threshold(sc, tolerance=1e-2, locate_ruptures=True):
        return statics.quasistatic_threshold(
            scene, particles, wj.Params(tilt=math.radians(20), rupture_separation=sc),
            start=0.05, tolerance=tolerance, locate_ruptures=locate_ruptures)

    # g_c(S_c) of a disordered pile has rupture-type pieces and fold-type plateaus: find a
    # rupture-type point (for the stored pile S_c = 0.03 is one; the list falls back over a wide
    # range should the statics change).
    step = 1e-4
    for sc in (0.03, 0.035, 0.04, 0.025, 0.045, 0.05, 0.02, 0.055, 0.06, 0.07):
        found = threshold(sc)
        if found.mechanism != "rupture":
            continue
        # the rupture piece must be wider than the finite-difference stencil
        below, above = threshold(sc - step), threshold(sc + step)
        if below.critical_pair == above.critical_pair == found.critical_pair:
            break
    else:
        pytest.fail("no rupture-triggered piece of g_c(S_c) among the S_c tried")
    assert found.dload_dSc > 0  # larger S_c, more stable (Fig. 2.15)
    fd = (above.value - below.value) / (2 * step)
    assert fd == pytest.approx(found.dload_dSc, rel=0.02)
    # locating the rupture by Newton lands on the threshold that bisection alone finds to 1e-6,
    # in fewer minimisations. This holds where both follow the same quasi-static path; on other
    # piles they part (seed 3, S_c = 0.05: located 1.1825, bisection 1.1930; the seed-4 pile of
    # the session-6 engine, S_c = 0.055: 0.7634 against 0.7444), because plain bisection applies
    # earlier ruptures at its load steps, not where they happen.
    tight = threshold(sc, tolerance=1e-6, locate_ruptures=False)
    assert tight.bisection_value == pytest.approx(found.value, rel=2e-6)
    assert found.minimisations + found.newton_minimisations < tight.minimisations


@pytest.fixture(scope="module")
def frozen_box():
    """A wet solid of the chapter-4 box (phi = 0.70, L = 8, 56 disks, ~4 bridges per disk,
    stretched ones included), frozen under the drive by tests/data/make_frozen_box.py:
    (scene, particles, bridged pairs, params)."""
    wj.enable_float64()
    d = np.load(os.path.join(os.path.dirname(__file__), "data", "frozen_box_L8.npz"))
    n = d["radius"].size
    scene = wj.Scene(wj.PeriodicBox(8.0), repulsion="nonlinear_spring", bridges="minimal",
                     body_forces=("cosine_drive",))
    particles = wj.Particles(d["position"], d["radius"], d["species"], np.ones(n, bool), None)
    params = wj.Params(dt=5e-4, stiffness=1e3, capillary_force=1.0, rupture_separation=0.01)
    return scene, particles, d["bridged"], params


def test_cosine_drive_equilibria_and_their_linear_response(frozen_box):
    """Under the non-conservative drive of eq. 4.1 the equilibria are zeros of the force
    residual in the centre-of-mass frame: the residual vanishes, the centre of mass stays, and
    dx*/dF0 from the Jacobian (the implicit derivative) matches central differences of
    equilibria at F0 +- h."""
    from wetjax.model.forces import Spring

    scene, particles, bridged, params = frozen_box
    static_scene = wj.Scene(scene.boundary, repulsion=Spring(0.5, onset=1e-6),
                            bridges="minimal", body_forces=("cosine_drive",))
    f0, h = 0.02, 1e-4
    params = params.replace(drive_amplitude=f0)
    model = statics._model(static_scene, particles, "cosine_drive")
    search = statics._Search(model, params, 1e-10, 200_000, 0.5, 0.3,
                             statics.fire_time_step(static_scene, particles, params))
    eq, ref = statics._initial_equilibrium(model, particles, search, f0, bridged)
    assert eq is not None and eq.max_force < 1e-9
    assert int(np.sum(eq.bridged & eq.active)) == len(bridged)  # none lost on the way
    mass = np.pi * np.asarray(particles.radius) ** 2
    com = lambda x: mass @ np.asarray(x) / mass.sum()  # noqa: E731
    args = [np.asarray(a) for a in (eq.pairs, eq.active, eq.bridged)]
    dx, _, _ = model.response(eq.mobile_position, *args, f0, params)
    ends = []
    for load in (f0 - h, f0 + h):
        x, fmax, slid = search.minimise(eq.mobile_position + np.asarray(dx) * (load - f0),
                                        *args, load, ref)
        assert not slid and fmax < 1e-9
        np.testing.assert_allclose(com(x), com(eq.mobile_position), atol=1e-12)
        ends.append(x)
    fd = (ends[1] - ends[0]) / (2 * h)
    scale = np.max(np.abs(fd))
    assert scale > 0
    np.testing.assert_allclose(np.asarray(dx), fd, atol=1e-3 * scale)


@run_bound
def test_cosine_drive_yield_of_a_frozen_box_is_bracketed(frozen_box):
    """The quasi-static yield of the frozen box: a threshold between a load that holds and one
    that flows, with its mechanism and a finite implicit log-slope (0 for a fold)."""
    from wetjax import driven_box as box

    scene, particles, bridged, params = frozen_box
    res = box.quasistatic_yield(scene, (particles, bridged), params, [0.01], start=0.1,
                                growth=1.5, tolerance=1e-2)
    r = res.results[0]
    assert r.low <= res.thresholds[0] <= r.high and r.high > r.low
    assert any(ok and g <= r.low * (1 + 1e-12) for g, ok in r.history)
    assert any(not ok and g >= r.high * (1 - 1e-12) for g, ok in r.history)
    assert res.mechanisms[0] in ("fold", "rupture")
    assert np.isfinite(res.log_slopes[0])
    assert (res.log_slopes[0] == 0.0) == (res.mechanisms[0] == "fold")
    with pytest.raises(wj.InvalidInputError, match="periodic box"):
        statics.quasistatic_threshold(
            wj.Scene(wj.Channel(6.0), repulsion="hertz", bridges="minimal"), particles, params,
            load="cosine_drive", start=0.01)
