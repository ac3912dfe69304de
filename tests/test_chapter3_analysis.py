"""The analysis helpers of experiments/chapter3.py on synthetic data (no simulation): the
weighted line of V(H) and P(H), the drift verdicts, when a height reached its steady level,
the loops' summaries."""

import math
import os

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def c3():
    """The analysis helpers of the chapter-3 experiment's rooms (experiments/channel/)."""
    import sys
    import types

    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    from channel import analysis, causes, common, heterogeneity, loops

    return types.SimpleNamespace(**{name: getattr(module, name) for module, names in (
        (analysis, ("acf_decay", "power_law", "poisson_verdict", "steady_from",
                    "weighted_line")),
        (heterogeneity, ("switching_verdict",)),
        (common, ("_heterogeneity", "model_verdict", "shown_command", "stratification")),
        (loops, ("loop_summary", "scaling_rows")),
        (causes, ("causes_summary", "causes_rows"))) for name in names})


def test_weighted_line_recovers_slope_offset_and_scales_errors(c3):
    h = np.array([18.0, 24.0, 30.0, 36.0])
    exact = c3.weighted_line(h, 0.58 * (h - 13.0), np.full(4, 0.1))
    assert exact["slope"] == pytest.approx(0.58) and exact["offset_H"] == pytest.approx(13.0)
    assert exact["chi2_per_dof"] == pytest.approx(0.0, abs=1e-20) and exact["points"] == 4
    # residuals 10x the stated errors: the errors grow with sqrt(chi2)
    noisy = 0.58 * (h - 13.0) + np.array([1.0, -1.0, -1.0, 1.0])
    small = c3.weighted_line(h, noisy, np.full(4, 0.1))
    assert small["chi2_per_dof"] > 100
    # the scaled error is the residual scatter's: sqrt(chi2 at unit errors = 2) x the error
    # propagated from unit errors (a tenth of that from errors of 10, which are not scaled)
    big = c3.weighted_line(h, noisy, np.full(4, 10.0))
    assert big["chi2_per_dof"] < 1
    assert small["slope_error"] == pytest.approx(big["slope_error"] / 10 * math.sqrt(2),
                                                 rel=1e-9)


def run(k, late_windows=16, rate=8.0):
    t = 50.0 * (np.arange(len(k)) + 1)
    return dict(time=t, kinetic_energy_per_disk=np.asarray(k, float), late_windows=late_windows,
                rupture_rate=np.full(len(k), rate), outside=0,
                disks_outside=np.zeros(len(k)), H=36.0,
                late=dict(injected_minus_dissipated=0.0, injected_minus_dissipated_error=1.0,
                          floor_share=1.0, V_from_K=13.0, T_G=60.0))


def test_drift_verdicts_and_the_steady_level(c3):
    rng = np.random.default_rng(1)
    rise = np.minimum(np.arange(80) / 20.0, 1.0) * 100.0  # settles at window 20
    flat = run(rise + rng.normal(0, 1.0, 80))
    v = c3.model_verdict(flat)
    assert v["steady"] and v["second_half_steady"] and v["escaped"] == 0
    reached = c3.steady_from(flat)
    assert 900.0 <= reached["time"] <= 1100.0  # window 20 of 50 time units
    assert reached["ruptures_per_disk"] == pytest.approx(8.0 * reached["time"])
    heating = run(np.arange(80) * 2.0 + rng.normal(0, 1.0, 80))
    assert not c3.model_verdict(heating)["steady"]
    # a disk outside for half a window or more is an escape; a brief dip an excursion
    dip = dict(flat, disks_outside=np.r_[np.zeros(79), 0.3])
    assert c3.model_verdict(dip)["escaped"] == 0 and c3.model_verdict(dip)["excursions"] == 0.3
    gone = dict(flat, disks_outside=np.r_[np.zeros(79), 1.0])
    assert c3.model_verdict(gone)["escaped"] == 1 and not c3.model_verdict(gone)["steady"]


def test_loop_summary_fits_the_way_down(c3):
    down = np.array([25.0, 20.0, 15.0, 10.0, 5.0])
    v = 18.0 * (np.sin(np.radians(down)) + 0.0002)
    lp = dict(down=dict(values=down, fluid=[True, True, True, True, False], V_x=v,
                        V_x_error=np.full(5, 0.01)),
              fluidize=[25.0, 30.0], solidify=[5.0, 10.0], dwell=500.0, setting="quick")
    s = c3.loop_summary(lp, "tilt_deg")
    assert s["fluidize"] == [27.5, 2.5] and s["solidify"] == [7.5, 2.5] and s["solidified"]
    assert s["V_fit"]["slope"] == pytest.approx(18.0) and s["V_fit"]["points"] == 4
    assert s["V_fit"]["offset_H"] == pytest.approx(-0.0002, abs=1e-9)
    g = dict(lp, down=dict(lp["down"], values=np.array([0.08, 0.06, 0.04, 0.02, 0.0]),
                           V_x=180.0 * np.array([0.08, 0.06, 0.04, 0.02, 0.0]) * 0.5),
             tilt=math.radians(30.0))
    assert c3.loop_summary(g, "gravity")["V_fit"]["slope"] == pytest.approx(180.0)


def test_model_pile_loops_are_why_rows_against_the_thesis_thresholds(c3):
    """The loops in a pile sedimented under the model's law: theta_F, theta_S and g_F against
    the thesis's 30 deg, 5 deg and 0.1, as rows that stay on the results page."""
    import sys

    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    from channel import loops

    down = np.array([25.0, 20.0, 15.0, 10.0, 5.0])
    tilt = dict(down=dict(values=down, fluid=[True] * 4 + [False],
                          V_x=18.0 * np.sin(np.radians(down)), V_x_error=np.full(5, 0.01)),
                fluidize=[25.0, 30.0], solidify=[5.0, 10.0], dwell=500.0, setting="quick",
                wall_s=1500.0, command="python experiments/chapter3.py --parts "
                "tilt_loop_model_pile")
    gravity = dict(tilt, down=dict(values=np.array([0.03, 0.0]), fluid=[True, True],
                                   V_x=np.array([2.0, 1.0]), V_x_error=np.full(2, 0.1)),
                   fluidize=[0.02, 0.04], solidify=None, tilt=math.radians(30.0),
                   command="python experiments/chapter3.py --parts gravity_loop_model_pile")
    parts = {"tilt_loop_model_pile": tilt, "gravity_loop_model_pile": gravity}
    out = {"tilt_loop_model_pile": c3.loop_summary(tilt, "tilt_deg"),
           "gravity_loop_model_pile": c3.loop_summary(gravity, "gravity")}
    rows = loops.loops_table(out, parts).splitlines()[2:]
    assert len(rows) == 2 and all(r.startswith("| why ") for r in rows)
    assert "theta_F within the bracket; theta_S within the bracket" in rows[0]
    assert "slope 18 +- " in rows[0] and "--parts tilt_loop_model_pile` (quick" in rows[0]
    assert "fluid from 0.03 +- 0.01 (bracket); fluid down to g = 0" in rows[1]
    assert "g_F -0.07, beyond the bracket" in rows[1]


def test_power_laws_of_the_way_down_and_their_row(c3):
    """V_x and T_G against the drive: exponents recovered from exact power laws, and the
    results row compares V_x's with eq. 3.19's 1 and T_G's with the fixed-energy sink's 2."""
    g = np.array([0.035, 0.03, 0.025, 0.02, 0.015, 0.0])
    fluid = [True] * 5 + [False]
    down = dict(values=g, fluid=fluid, V_x=2.0 * (g / 0.02) ** 0.1, V_x_error=np.full(6, 0.02),
                T_G=8000.0 * g**2, T_G_error=0.05 * 8000.0 * g**2 + 1e-9)
    lp = dict(down=down, fluidize=[0.02, 0.04], solidify=None, dwell=5000.0, setting="full",
              tilt=math.radians(30.0))
    s = c3.loop_summary(lp, "gravity")
    assert s["scaling"]["V_x"]["exponent"] == pytest.approx(0.1)
    assert s["scaling"]["T_G"]["exponent"] == pytest.approx(2.0)
    assert s["scaling"]["T_G"]["points"] == 5  # the solid plateau at g = 0 is left out
    row = c3.scaling_rows(s, "gravity loop", "g sin(theta)", "3.19", "cmd")[0]
    assert "V_x ~ (g sin(theta))^(0.10 +- " in row and "T_G ~ (g sin(theta))^(2.00 +- 0.07)" in row
    assert "5 plateaus" in row and "-0.9 (" in row
    assert row.startswith("| why V_x does not follow eq. 3.19:")  # stays on the results page
    # a loop stored before the books were kept has no such row
    assert c3.scaling_rows(c3.loop_summary(dict(lp, down=dict(
        values=g, fluid=fluid, V_x=down["V_x"], V_x_error=down["V_x_error"])), "gravity"),
        "gravity loop", "g", "3.19", "cmd") == []
    assert c3.power_law([1.0, 2.0, 4.0], [3.0, 12.0, 48.0], [0.1, 0.4, 1.6])["exponent"] == (
        pytest.approx(2.0))


def test_loop_causes_summary_and_rows(c3):
    """Part loop_causes' verdicts: the direct thresholds bracket g_F, the A = 1e3 control
    names the stiffness when it holds where A = 1e4 flows, the stepped tilt names the steps
    when it holds where the straight tilt flows, the drag row compares V_x with 180 g
    sin(theta) and m g sin(theta) / b."""
    def leg(gravity, flows, v, tilt=30.0, drag=0.0, floor=20):
        return dict(tilt_deg=tilt, gravity=gravity, drag=drag, duration=300.0, flows=flows,
                    V_x=v, T_G=1.0, bridges_to_floor=floor)

    runs = [dict(label="direct_g0.02", legs=[leg(0.02, False, 0.001)]),
            dict(label="direct_g0.04", legs=[leg(0.04, True, 4.0, floor=0)]),
            dict(label="direct_g0.1", legs=[leg(0.1, True, 6.0, floor=0)]),
            dict(label="direct_g0.04_A1e3", legs=[leg(0.04, False, 0.0005)]),
            dict(label="direct_g0.04_half_dt", legs=[leg(0.04, True, 3.9, floor=0)]),
            dict(label="stepped_to_30deg", legs=[leg(0.1, False, 0.0, tilt=25.0),
                                                 leg(0.1, False, 0.001)]),
            dict(label="model_pile_g0.04", legs=[leg(0.04, False, 0.0)],
                 residual_kinetic_energy=2e-7),
            dict(label="model_pile_g0.07", legs=[leg(0.07, True, 3.0, floor=0)]),
            dict(label="model_pile_tilt_steps", legs=[leg(0.1, False, 0.0, tilt=a)
                                                      for a in (0.0, 5.0, 10.0)]
                 + [leg(0.1, True, 1.0, tilt=15.0)]),
            dict(label="drag_control", mean_mass=0.8, legs=[
                leg(0.1, True, 6.0), leg(0.1, True, 4.0, drag=0.0044),
                leg(0.02, True, 1.0, drag=0.0044)])]
    runs[0]["residual_kinetic_energy"] = 7e-4
    part = dict(setting="quick", wall_s=600.0, record=50.0, runs=runs,
                command="python experiments/chapter3.py --parts loop_causes")
    s = c3.causes_summary(part)
    assert [x["gravity"] for x in s["drag_control"]] == [0.1, 0.02]  # the legs with a drag
    assert s["drag_control"][0]["eq_3_19"] == pytest.approx(9.0)
    assert s["drag_control"][0]["drag_limit"] == pytest.approx(0.8 * 0.05 / 0.0044)
    rows = c3.causes_rows(s, part, (0.03, 0.01))
    assert len(rows) == 6 and all(r.count(" | ") == 4 for r in rows)
    assert all(r.startswith("| why ") for r in rows)  # the results page's, not the README's
    assert "g = 0.02: holds" in rows[0] and "g = 0.04: flows" in rows[0]
    assert "the stiffness A = 1e4 lowers g_F; dt / 2 changes nothing" in rows[1]
    assert "A = 1e3: g = 0.04: holds" in rows[1]
    assert "the steps strengthen the pile" in rows[2] and "every t = 300" in rows[2]
    assert "holds at g = 0.04, where the stored pile flows" in rows[3]
    assert "holds: 2e-07 (g = 0.04; the stored pile at g = 0.02: 0.0007)" in rows[3]
    assert "g_F in 0.02-0.04, overlapping the gravity loop's 0.02-0.04: its low-g plateaus " \
        "are not the cause" in rows[0]
    assert "apart from the gravity loop's 0.06-0.1" in c3.causes_rows(s, part, (0.08, 0.02))[0]
    assert "leaves the pile vibrating (residual K x3.5e+03)" in rows[3]
    assert "holds to 10 deg, flows at 15 deg" in rows[4]
    assert "| theta_F = 12.5 +- 2.5 deg: -17.5 deg, beyond the bracket of 30 |" in rows[4]
    assert "V_x falls with g under a drag; below m g sin(theta) / b at every g" in rows[5]
    assert "--parts loop_causes` (quick, 10 min)" in rows[5]
    fast = [dict(r, legs=[leg(0.1, False, 0.0, tilt=25.0), leg(0.1, True, 2.0)])
            if r["label"] == "stepped_to_30deg" else r for r in runs]
    assert ("the steps alone do not strengthen the pile; theta_F = 27.5 +- 2.5 deg: within "
            "the bracket of 30") in c3.causes_rows(c3.causes_summary(dict(part, runs=fast)),
                                                    part)[2]
    flows_too = [dict(r, legs=r["legs"][:-1] + [leg(0.04, True, 4.0)])
                 if r["label"] == "direct_g0.04_A1e3" else r for r in runs]
    assert "not the stiffness" in c3.causes_rows(c3.causes_summary(
        dict(part, runs=flows_too)), part)[1]


def test_a_part_extends_its_own_stored_runs_and_refuses_another_protocols(tmp_path):
    """common.stored_runs: a file of the same protocol is read and may be written back (with
    every run kept) without --force; one of another protocol gives no runs and stays
    protected."""
    import json
    import sys

    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    from channel import common

    from wetjax.io.results import OutputExistsError

    same, other = tmp_path / "same.json", tmp_path / "other.json"
    for path, setting in ((same, "quick"), (other, "full")):
        path.write_text(json.dumps(dict(setting=setting, runs=[dict(label="a", x=1)])))
    runs = common.stored_runs(str(same), setting="quick")
    assert runs == {"a": dict(label="a", x=1)}
    common.RESULTS.write_json(str(same), dict(setting="quick", runs=list(runs.values())))
    assert common.stored_runs(str(other), setting="quick") == {}
    with pytest.raises(OutputExistsError):
        common.RESULTS.write_json(str(other), dict(setting="quick", runs=[]))
    # --force: an earlier run's file is ignored (the part starts over), this run's is read
    fresh = tmp_path / "fresh.json"
    fresh.write_text(json.dumps(dict(setting="quick", runs=[dict(label="old")])))
    common.RESULTS.force = True
    try:
        assert common.stored_runs(str(fresh), setting="quick") == {}
        common.RESULTS.write_json(str(fresh), dict(setting="quick", runs=[dict(label="new")]))
        assert list(common.stored_runs(str(fresh), setting="quick")) == ["new"]
    finally:
        common.RESULTS.force = False


def test_loop_causes_leg_means_use_each_legs_own_records():
    """A leg's V_x is the mean of its own last three records, never of an earlier leg's; runs
    stored without a leg index are split where the leg parameters change."""
    import sys

    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    from channel import causes

    def rec(v, tilt, leg=None):
        r = dict(V_x=v, T_G=2 * v, tilt_deg=tilt, gravity=0.1, drag=0.0)
        return r if leg is None else dict(r, leg=leg)

    legs = [dict(tilt_deg=25.0, V_x=9.0, T_G=9.0), dict(tilt_deg=30.0, V_x=9.0, T_G=9.0)]
    for indexed in (True, False):
        records = [rec(0.0, None)] + [rec(1.0, 25.0, 0 if indexed else None)] + [
            rec(v, 30.0, 1 if indexed else None) for v in (2.0, 4.0, 6.0, 8.0)]
        means = causes._leg_means(dict(legs=legs, records=records))
        assert [m["V_x"] for m in means] == [1.0, 6.0] and means[1]["T_G"] == 12.0


def test_acf_decay_recovers_an_exponential(c3):
    lags = np.arange(41)
    d = c3.acf_decay(np.exp(-lags / 160.0))
    assert d["steps"] == pytest.approx(160.0) and d["lags"] == 40 and d["extrapolated"]
    assert c3.acf_decay(np.array([1.0, -0.1, -0.2])) is None


def test_heterogeneity_series_and_stratification(c3):
    """Delta rho of the late mean profile with its jackknife error (zero for identical
    windows, growing with their scatter); the stratification's sign: dense on top is
    positive (the Leidenfrost ordering)."""
    y = np.arange(36) + 0.5
    dense_top = 0.2 + 0.4 * (y > 20)
    windows = np.tile(dense_top, (10, 1))
    out = c3._heterogeneity(windows, 36.0, 5)
    assert out["late_delta_rho"]["mean"] == pytest.approx(0.4)
    assert out["late_delta_rho"]["error"] == pytest.approx(0.0, abs=1e-12)
    assert out["delta_rho"].shape == (10,) and out["late_delta_rho"]["windows"] == 5
    rng = np.random.default_rng(1)
    noisy = windows + rng.normal(0, 0.05, windows.shape)
    assert c3._heterogeneity(noisy, 36.0, 5)["late_delta_rho"]["error"] > 0.005
    assert c3.stratification(dense_top, 36.0) == pytest.approx(0.4)
    assert c3.stratification(dense_top[::-1], 36.0) == pytest.approx(-0.4)


def test_results_go_to_the_repository_figures(c3):
    """The experiment's default output folder is the repository's figures/ (not one beside
    the experiment's modules)."""
    from channel import common

    assert os.path.samefile(common.FIGURES, os.path.join(ROOT, "figures"))


def test_a_full_setting_row_names_the_command_that_writes_under_figures_full(c3):
    shown = c3.shown_command
    quick = dict(command="python experiments/chapter3.py --parts leidenfrost", setting="quick")
    assert shown(quick) == quick["command"]
    # a full run's file written before the command carried the flags, and one with --full only
    for command in ("python experiments/chapter3.py --parts leidenfrost",
                    "python experiments/chapter3.py --parts leidenfrost --full"):
        assert shown(dict(command=command, setting="full")) == (
            "python experiments/chapter3.py --parts leidenfrost --full --out figures/full")


def test_poisson_and_switching_verdicts(c3):
    poisson_verdict, switching_verdict = c3.poisson_verdict, c3.switching_verdict
    # 1e6 samples correlated over 125 steps: 4000 independent, ratio's error 0.81 x 0.022
    text = poisson_verdict(0.81, 1_000_000, 125)
    assert "0.81 +- 0.018" in text and "narrower than Poisson" in text
    assert "Poisson within 2 sigma" in poisson_verdict(1.01, 1_000_000, 125)
    assert "wider than Poisson" in poisson_verdict(1.2, 1_000_000, 125)
    assert "not known" in poisson_verdict(0.8, 1000, None)
    assert switching_verdict(None, None).startswith("switching not measured")
    assert switching_verdict(0, None).startswith("the plug never switched")
    assert "too few" in switching_verdict(3, 0.19)
    assert switching_verdict(12, 0.9).startswith("switching irregular")
    assert "against the claim" in switching_verdict(12, 0.1)


def test_power_balance_over_the_late_windows(experiment_import):
    _balance = experiment_import("channel.g1")._balance

    run = {"late_windows": 4, "power_injected_per_disk": [9.0, 9.0, 2.0, 2.0, 2.0, 2.0],
           "power_dissipated_per_disk": [1.0, 1.0, 1.0, 1.0, 2.0, 2.0]}
    ratio, error = _balance(run)  # the first two windows are not late
    assert ratio == pytest.approx(8.0 / 6.0)
    # ratios 2, 2, 1, 1: lag-1 autocorrelation 0.25 widens the error by sqrt(1.25 / 0.75)
    assert error == pytest.approx(np.std([2, 2, 1, 1], ddof=1) / 2 * math.sqrt(1.25 / 0.75))
    one = dict(run, late_windows=1)
    assert math.isnan(_balance(one)[1])
