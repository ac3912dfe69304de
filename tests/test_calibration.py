"""Calibration of model parameters against yield thresholds (optax, implicit derivatives)."""

import math

import numpy as np
import optax
import pytest
from conftest import run_bound

import wetjax as wj
from wetjax.errors import InvalidInputError
from wetjax.studies import calibration as cal


def _power_law(values):
    """Thresholds g_k = c_k f_LB S_c^q_k with their exact derivatives."""
    c, q = np.array([1.3, 0.7]), np.array([0.2, 0.5])
    f, s = values.get("capillary_force", 1.0), values.get("rupture_separation", 0.01)
    g = c * f * s**q
    return g, {"capillary_force": g / f, "rupture_separation": g * q / s}


def test_fit_recovers_known_parameters_of_a_model_with_exact_derivatives():
    targets, _ = _power_law({"capillary_force": 1.0, "rupture_separation": 0.01})
    both = cal.fit_thresholds(_power_law, targets,
                              {"capillary_force": 0.5, "rupture_separation": 0.03},
                              tolerance=1e-8)
    assert both.converged and both.evaluations <= 8
    assert both.values["capillary_force"] == pytest.approx(1.0, rel=1e-6)
    assert both.values["rupture_separation"] == pytest.approx(0.01, rel=1e-6)
    # a first-order optax optimizer works through the same interface, with more evaluations
    adam = cal.fit_thresholds(_power_law, targets, {"capillary_force": 0.5},
                              optimizer=optax.adam(0.1), tolerance=1e-3, max_evaluations=300)
    assert adam.converged and adam.evaluations > both.evaluations
    assert adam.values["capillary_force"] == pytest.approx(1.0, rel=2e-3)
    with pytest.raises(InvalidInputError, match="targets"):
        cal.fit_thresholds(_power_law, [1.0, -2.0], {"capillary_force": 1.0})
    with pytest.raises(InvalidInputError, match="start"):
        cal.fit_thresholds(_power_law, targets, {"capillary_force": 0.0})


def test_backtracking_keeps_gauss_newton_from_diverging():
    """r = arctan(log p - log p*): a full Gauss-Newton (Newton) step from 2 away overshoots and
    diverges (-3.5, 13.9, ...); halving the steps that do not lower the loss converges, and the
    loss of the accepted points falls monotonically."""
    truth = 0.01

    def model(values):
        u = math.log(values["rupture_separation"] / truth)
        g = np.array([1.0 + math.atan(u)])
        return g, {"rupture_separation": np.array([1.0 / (1.0 + u * u)
                                                    / values["rupture_separation"]])}

    start = {"rupture_separation": truth * math.exp(2.0)}
    fit = cal.fit_thresholds(model, [1.0], start, tolerance=1e-8, max_evaluations=40)
    assert fit.converged and fit.stopped == "converged"
    assert fit.values["rupture_separation"] == pytest.approx(truth, rel=1e-6)
    accepted = [h["loss"] for h in fit.history if not h.get("rejected")]
    assert any(h.get("rejected") for h in fit.history)
    assert all(b < a for a, b in zip(accepted, accepted[1:], strict=False))
    plain = cal.fit_thresholds(model, [1.0], start, tolerance=1e-8, max_evaluations=3,
                               backtrack=False)
    assert not plain.converged and abs(math.log(plain.values["rupture_separation"] / truth)) > 2
    # no step can help: halvings run out and the fit says so, keeping the best point
    flat = cal.fit_thresholds(lambda v: (np.array([2.0 + 0.1 * (v["capillary_force"] - 1) ** 2]),
                                         {"capillary_force": np.array([
                                             0.2 * (v["capillary_force"] - 1) - 1.0])}),
                              [1.0], {"capillary_force": 1.0}, max_halvings=2)
    assert flat.stopped == "no_descent" and flat.values == {"capillary_force": 1.0}
    with pytest.raises(InvalidInputError, match="max_halvings"):
        cal.fit_thresholds(model, [1.0], start, max_halvings=-1)


def test_calibration_recovers_the_bridge_force_of_a_pile_from_its_thresholds():
    """Synthetic target: the dynamic yield threshold (gravity) of a one-layer wet pile at 75 deg
    with f_LB = 1; the calibration starts at f_LB = 0.7 and finds f_LB = 1 again, with the
    gradient from the threshold's implicit derivative through the dynamics (one tilt keeps the
    test short: several tilts and parameters run through the same code, tested above)."""
    particles, channel = wj.configurations.regular_pile(1, per_layer=4)
    scene = wj.Scene(channel, repulsion="hertz", bridges="minimal_smooth", drag=True,
                     body_forces="gravity")
    params = wj.Params(dt=5e-4, drag=0.5, rupture_separation=0.01, rupture_width=1e-3,
                       gravity=3.0)
    tilts = [math.radians(75.0)]
    kw = dict(t_end=3.0, tolerance=1e-3)
    truth = cal.pile_thresholds(scene, particles, params, tilts, ("capillary_force",), **kw)
    targets, _ = truth({"capillary_force": 1.0})
    fit = cal.pile_thresholds(scene, particles, params, tilts, ("capillary_force",),
                              guess=0.7 * targets, **kw)
    result = cal.fit_thresholds(fit, targets, {"capillary_force": 0.7}, tolerance=5e-3,
                                max_evaluations=6)
    assert result.converged, result.history
    assert result.values["capillary_force"] == pytest.approx(1.0, rel=1e-2)
    # every threshold search on this pile ran the one compiled value-and-gradient program
    from wetjax.studies import yielding

    cached = yielding._displacement_and_gradient(
        scene, ("gravity", "capillary_force"), yielding.SUDDEN, 5e-4, 3.0, 500)
    assert cached._cache_size() == 1
    with pytest.raises(InvalidInputError, match="cannot fit"):
        cal.pile_thresholds(scene, particles, params, tilts, ("dt",), **kw)


@run_bound
def test_quasistatic_calibration_recovers_the_rupture_separation_of_a_disordered_pile():
    """Synthetic target: the quasi-static threshold of the stored 60-disk wet pile at 20 deg with
    S_c = 0.03 (a rupture-triggered piece of g_c(S_c), see tests/test_statics.py); the fit starts
    0.5 % below it on the same piece and lands on S_c = 0.03 again. A regular pile fails by a fold
    at every S_c: its thresholds carry no information on S_c and the fit says so after one
    evaluation instead of repeating it."""
    from test_statics import stored_pile

    particles, channel = stored_pile()
    scene = wj.Scene(channel, repulsion="nonlinear_spring_smooth", bridges="minimal",
                     body_forces="gravity")
    kw = dict(start=0.05, tolerance=1e-3)
    tilts = [math.radians(20.0)]
    truth = cal.quasistatic_thresholds(scene, particles, wj.Params(), tilts, **kw)
    targets, slope = truth({"rupture_separation": 0.03})
    assert truth.results[0][0].mechanism == "rupture" and slope["rupture_separation"][0] > 0
    fn = cal.quasistatic_thresholds(scene, particles, wj.Params(), tilts, **kw)
    fit = cal.fit_thresholds(fn, targets, {"rupture_separation": 0.03 * 0.995}, tolerance=1e-5,
                             max_evaluations=5)
    assert fit.converged and fit.stopped == "converged", fit.history
    assert fit.values["rupture_separation"] == pytest.approx(0.03, rel=1e-3)
    assert all(row[0].critical_pair == truth.results[0][0].critical_pair for row in fn.results)

    regular, box = wj.configurations.regular_pile(2)
    scene = wj.Scene(box, repulsion="nonlinear_spring_smooth", bridges="minimal",
                     body_forces="gravity")
    fold = cal.quasistatic_thresholds(scene, regular, wj.Params(), [math.radians(70.0)],
                                      start=0.3)
    flat = cal.fit_thresholds(fold, [1.1], {"rupture_separation": 0.05})
    assert flat.stopped == "no_sensitivity" and flat.evaluations == 1 and not flat.converged
    with pytest.raises(InvalidInputError, match="rupture_separation only"):
        fold({"capillary_force": 1.0})
