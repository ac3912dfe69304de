"""The analysis helpers of experiments/chapter4.py (experiments/isochoric/) on hand-made inputs
whose answers are known (no simulation): brackets and their seed means, the fits on exact
power laws and lines, the stress checks on an exact sine, the seeds pooled at the thesis's N,
the 2-sigma verdicts at their edges, the settings files and the table's claim order."""

import math
import os
import types

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def c4(experiment_import):
    """The chapter-4 experiment's rooms (experiments/isochoric/)."""
    return types.SimpleNamespace(**{name: experiment_import(f"isochoric.{name}")
                                    for name in ("analysis", "common", "loop", "rows")})


def bracket(low, high):
    return {"low": low, "high": high, "value": 0.5 * (low + high), "error": 0.5 * (high - low)}


# --- brackets -------------------------------------------------------------------------------
def test_brackets_in_and_out_of_json(c4):
    a = c4.analysis
    assert a.as_bracket(None) is None
    assert a.as_bracket([1.0, 2.0]) == bracket(1.0, 2.0)  # a NamedTuple stored as a pair
    stored = bracket(3.0, 5.0)
    assert a.as_bracket(stored) is stored
    assert a.brackets_json([None, a.box.Bracket(0.25, 0.75)]) == [None, bracket(0.25, 0.75)]
    with pytest.raises(TypeError):
        a.jsonable(object())


def test_combine_takes_the_larger_of_half_width_and_seed_spread(c4):
    Bracket = c4.analysis.box.Bracket
    # midpoints 1.5 and 5.5: standard error of the mean 2, half widths 0.5
    far = c4.analysis.combine([Bracket(1.0, 2.0), Bracket(5.0, 6.0)])
    assert far["value"] == pytest.approx(3.5) and far["error"] == pytest.approx(2.0)
    assert far["seeds"] == 2 and far["brackets"][1] == bracket(5.0, 6.0)
    # the same midpoint twice: no spread, the half width is the error
    same = c4.analysis.combine([Bracket(1.0, 3.0), Bracket(1.0, 3.0)])
    assert same["value"] == pytest.approx(2.0) and same["error"] == pytest.approx(1.0)
    one = c4.analysis.combine([Bracket(4.0, 4.5)])
    assert one["value"] == pytest.approx(4.25) and one["error"] == pytest.approx(0.25)


# --- verdicts -------------------------------------------------------------------------------
def test_sigma_verdict_edges(c4):
    v = c4.analysis.sigma_verdict
    assert v(1.5, 0.25, 1.0) == "+50% (within 2 sigma)"  # exactly 2 sigma: not beyond
    assert v(1.5, 0.2, 1.0) == "+50% (beyond 2 sigma)"
    assert v(0.5, 0.2, 1.0) == "-50% (beyond 2 sigma)"
    assert v(1.5, 0.15, 1.0, 0.2) == "+50% (within 2 sigma)"  # hypot(0.15, 0.2) = 0.25
    assert v(1.0 + 1e-9, None, 1.0) == "+0% (beyond 2 sigma)"  # no error: any difference
    assert v(1.0, None, 1.0) == "+0% (within 2 sigma)"
    assert c4.analysis.pm(0.0083, 0.0001) == "0.0083 +- 0.0001"
    assert c4.analysis.pm(1.23456, None) == "1.23"


def test_single_seed_verdict_at_the_two_sided_five_percent_level(c4):
    v = c4.analysis.single_seed_verdict
    assert v(None) == "" and v({}) == ""
    assert "within the seed scatter" in v({"p_below": 0.025})
    assert "outside the seed scatter" in v({"p_below": 0.0249})


def test_phase_verdict(c4):
    ph = {"L": 1.0, "rows": [
        {"phi": 0.705, "solidify": [bracket(0.147, 0.149), bracket(0.5, 0.6)],
         "fluidize": [bracket(0.3, 0.4), None]},
        {"phi": 0.80, "solidify": [bracket(0.1, 0.3), bracket(0.5, 0.5)],
         "fluidize": [bracket(0.6, 0.6), None]}]}
    text = c4.analysis.phase_verdict(ph)
    # F_s L = 0.148 +- 0.001 at phi 0.705 (within 0.01 of 0.70): the thesis's; the row at 0.80
    # (0.2 +- 0.1) is not compared
    bits = text.split("; ", 3)
    assert bits[0] in ("F_s L at phi 0.705 +0% (within 2 sigma)",
                       "F_s L at phi 0.705 -0% (within 2 sigma)")
    assert bits[1].endswith("not everywhere above the S_c = 0.01 fluidization line")  # 0.5 < 0.6
    # F_s 0.148 -> 0.2 +- 0.1 is flat within 2 sigma; F_f 0.35 +- 0.05 -> 0.6 rises; the
    # S_c = 0.05 line 0.55 +- 0.05 -> 0.5 is flat; its fluidization line has no point
    assert bits[2] == ("rises toward RCP beyond 2 sigma between neighbouring phi: F_s at 0 of 1,"
                       " F_f at 1 of 1, F_s(S_c = 0.05) at 0 of 1")
    assert bits[3] == "F_f / F_s = 2.4-3.0 (thesis 1.54 at 0.70; row 4b)"  # 0.35/0.148, 0.6/0.2
    above = {"L": 1.0, "rows": ph["rows"][:1]}
    assert "lies above the S_c = 0.01" in c4.analysis.phase_verdict(above)
    assert c4.analysis.phase_verdict({"L": 1.0, "rows": []}) == "-"


def test_statics_and_dry_checks_verdicts(c4):
    a = c4.analysis
    assert a.statics_verdict(None) == "" and a.statics_verdict({"xi_gradient": None}) == ""
    folds = {"xi_gradient": {"mechanisms": ["fold", "fold"], "at_rupture_separation": 0.02},
             "xi_secant": 0.09}
    assert "every quasi-static threshold at S_c = 0.02 is a fold" in a.statics_verdict(folds)
    sweep = {"exponent": 0.84, "exponent_error": 0.035}
    assert "is not a static strength" in a.statics_verdict(folds, sweep)
    noisy = {**folds, "xi_secant": 0.7, "xi_secant_error": 0.1}  # 0.84 - 2 x 0.106 < 0.7
    assert "0.70 +- 0.10 lies within 2 sigma" in a.statics_verdict(noisy, sweep)
    close = {**folds, "xi_secant": 0.8}
    assert "within 2 sigma of the sweep's" in a.statics_verdict(close, sweep)
    mixed = {"xi_gradient": {"mechanisms": ["fold", "rupture"], "at_rupture_separation": 0.01}}
    assert a.statics_verdict(mixed) == "; gradients: mechanisms fold, rupture"
    assert a.dry_checks_verdict({"prefactor_seed_error": None}) == ""
    text = a.dry_checks_verdict({"prefactor_seed_mean": 4.62, "prefactor_seed_error": 0.1,
                                 "damping_for_thesis_prefactor": 4.0})
    assert text == ("; prefactor -50% (beyond 2 sigma): the thesis's 9.24 would need the "
                    "damping x 4")


# --- fits -----------------------------------------------------------------------------------
def test_dry_fit_uses_the_steady_points_only(c4):
    amp = np.array([1e-3, 1e-2, 1e-1, 1.0, 1e-5])
    dv = 9.24 * amp**0.64
    p_in = np.full(5, 10.0)
    # steady within 10 % of P_in, the edge included (9.0); the last point is 50 % off
    p_out = np.array([10.0, 9.5, 10.5, 9.0, 5.0])
    dv[-1] = 100.0  # and far off the law: a fit through it would not give 9.24
    out = {"amplitude": amp, "delta_vy": -dv, "delta_vy_error": 0.01 * dv,
           "power_injected": p_in, "power_dissipated": p_out}
    c4.analysis.dry_fit(out)
    assert out["steady"].tolist() == [True, True, True, True, False]
    assert out["fit"]["points"] == 4
    assert out["fit"]["prefactor"] == pytest.approx(9.24)
    assert out["fit"]["exponent"] == pytest.approx(0.64)


def test_dry_checks_analysis_damping_slope(c4):
    amp = np.array([0.01, 0.1])
    base = 2.0 * amp**0.64  # seed 0's prefactor 2 at the exponent 0.64
    cases = [{"label": "seed 0", "kind": "seed", "value": 0, "delta_vy": base},
             {"label": "seed 1", "kind": "seed", "value": 1, "delta_vy": 1.5 * base},
             {"label": "seed 0, damping 4", "kind": "damping", "value": 4.0,
              "delta_vy": -2.0 * base}]  # Delta v_y ~ damping^0.5 (the sign is not read)
    res = c4.analysis.dry_checks_analysis({"amplitude": amp, "cases": cases})
    assert res["over_seed_0"] == {"seed 1": pytest.approx(1.5),
                                  "seed 0, damping 4": pytest.approx(2.0)}
    assert res["prefactor_by_seed"] == pytest.approx([2.0, 3.0])
    assert res["prefactor_seed_mean"] == pytest.approx(2.5)
    assert res["prefactor_seed_error"] == pytest.approx(0.5)
    assert res["damping_log_slope"] == pytest.approx(0.5)
    assert res["damping_for_thesis_prefactor"] == pytest.approx((9.24 / 2.0) ** 2)


def test_fsl_fit_on_an_exact_inverse_law(c4):
    points = [{"L": L, "FsL": 0.148, "error": 0.006, "dwell": 1000.0}
              for L in (18.0, 24.0, 30.0)]
    fit = c4.analysis.fsl_fit(points)
    assert fit["slope"] == pytest.approx(0.148) and fit["slope_unweighted"] == pytest.approx(0.148)
    assert fit["intercept"] == pytest.approx(0.0, abs=1e-12)
    assert fit["L"] == [18.0, 24.0, 30.0] and fit["dwell"] == 1000.0 and fit["points"] == 3


def test_statics_summary_secant_and_gradient(c4):
    scs = [0.007, 0.01, 0.014]
    points = [{"seed": seed, "rupture_separation": sc, "threshold": c * sc**0.5,
               "FL": 12 * c * sc**0.5, "log_slope": slope, "mechanism": "fold"}
              for seed, c, slope in ((0, 1.0, 0.0), (1, 2.0, 0.2)) for sc in scs]
    points.append({"seed": 2, "rupture_separation": 0.01, "error": "no equilibrium"})
    out = {"rupture_separations": scs, "points": points}
    c4.analysis.statics_summary(out)
    g = out["xi_gradient"]
    assert g["value"] == pytest.approx(0.1) and g["error"] == pytest.approx(0.1)
    assert g["seeds"] == 2 and g["mechanisms"] == ["fold", "fold"]
    assert out["xi_secant"] == pytest.approx(0.5) and out["xi_secant_seeds"] == 2


def _viscosity_run(phi, eta, temperature):
    return {"phi": float(np.mean(phi)), "by_window": {"delta_vy": [[1.0, 1.1]]},
            "checks": {"replicas": [{"viscosity": {"area_fraction": phi, "eta": eta,
                                                   "temperature": temperature}},
                                    {"F0": 0.001}]}}  # a solid replica: no viscosity


def test_viscosity_collapse_of_an_exact_law(c4):
    rng = np.random.default_rng(0)
    runs = []
    for lo in (0.60, 0.70):
        phi = np.linspace(lo, lo + 0.1, 6)
        runs.append(_viscosity_run(phi, 2.0 / (0.84 - phi), rng.uniform(0.1, 1.0, 6)))
    out = {"rho_c": 0.84, "runs": runs}
    assert c4.analysis.viscosity_points(out).shape == (12, 4)
    c = c4.analysis.viscosity_collapse(out)
    assert c["fit_vs_rho_c_minus_rho"]["exponent"] == pytest.approx(-1.0)
    assert c["fit_vs_rho_c_minus_rho"]["prefactor"] == pytest.approx(2.0)
    assert c["exponent_by_run"] == pytest.approx([-1.0, -1.0]) and c["runs"] == 2
    assert c["with_temperature"]["exponent_temperature"] == pytest.approx(0.0, abs=1e-9)
    assert c["log_scatter_rho_only"] == pytest.approx(0.0, abs=1e-9)
    assert c4.analysis.steadiness(out) == pytest.approx(0.1 / 1.1)
    few = {"rho_c": 0.84, "runs": [_viscosity_run(np.array([0.7, 0.9]), np.ones(2), np.ones(2))]}
    assert c4.analysis.viscosity_collapse(few) is None  # one point below rho_c


# --- the stress checks ----------------------------------------------------------------------
def test_stress_checks_eq_4_6_and_the_momentum_balance(c4):
    L, n, bins, f0 = 20.0, 400, 64, 0.01
    x = (np.arange(bins) + 0.5) * L / bins
    sine = np.sin(2 * np.pi * x / L)
    predicted = n / L**2 * L * f0 / (2 * np.pi)
    stress = np.zeros((1, bins, 2, 2, 2))
    stress[0, :, 1, 0, 1] = 0.9 * predicted * sine  # static S_xy: 0.9 x eq. 4.6
    stress[0, :, :, 0, 0] = 0.5  # S_xx uniform (kinetic + static = 1)
    prof = {"profile_stress": stress, "profile_stress_error": np.full_like(stress, 1e-4),
            # denser where the drive pushes up: n F_y has a mean (a net force), which moves the
            # centre of mass and is no stress gradient
            "profile_count": (n / bins * (1 + 0.5 * np.cos(2 * np.pi * x / L)))[None, :],
            "profile_shear_rate": np.zeros((1, bins)),
            "profile_area_fraction": np.full((1, bins, 1), 0.7),
            "profile_temperature": np.ones((1, bins))}
    entry = c4.analysis.stress_checks(prof, x, L, n, [f0], [False])["replicas"][0]
    assert entry["Sxy_sine_amplitude"] == pytest.approx(0.9 * predicted)
    assert entry["ratio_to_eq_4_6"] == pytest.approx(0.9)
    # the integral of n F_y less its mean, rho F0 (cos + cos(2 k x) / 4), has eq. 4.6's sine
    # (midpoint rule)
    assert entry["ratio_to_momentum_balance"] == pytest.approx(0.9, rel=1e-3)
    assert entry["Sxx_relative_spread"] == pytest.approx(0.0, abs=1e-12)
    assert "viscosity" not in entry and "ratio_to_momentum_balance_with_rate" not in entry
    # half the drive's force going into momentum (d(rho U_y)/dt): the stress balances the rest
    rate = (n / L**2) * f0 * np.cos(2 * np.pi * x / L)[None, :] * 0.5
    with_rate = c4.analysis.stress_checks(prof, x, L, n, [f0], [False], rate)["replicas"][0]
    assert with_rate["ratio_to_momentum_balance_with_rate"] == pytest.approx(1.8, rel=1e-3)


def test_stretched_beyond_counts_bins_above_each_tolerance(c4):
    edges = np.arange(0, 21) * 5e-4  # 20 bins of 5e-4
    counts = np.zeros((1, 20))
    counts[0, 0], counts[0, 1], counts[0, 4] = 30.0, 10.0, 10.0  # below 5e-4, below 1e-3, 2e-3
    prof = {"distributions": {"bridge_separation": {"edges": edges, "counts": counts}},
            "bridges_per_disk": [1.0], "N": 100}  # 50 bridges
    out = c4.analysis.stretched_beyond(prof)
    assert list(out) == ["0", "0.0005", "0.001", "0.002"]
    assert [float(out[k][0]) for k in out] == pytest.approx([1.0, 0.4, 0.2, 0.2])


# --- the ensemble's transient ---------------------------------------------------------------
def test_rigid_body_and_relaxation_times(c4):
    t = np.arange(10.0)
    out = {"late_from": 5.0, "fluid": [False, True], "transient": {
        "time": t, "com_vy": np.stack([0.02 * t, t]),
        "body_acceleration_y": np.array([[0.01] * 10, [1.0] * 10]),
        "first_bin_vy": np.stack([0.02 * t + 0.01, t]), "central_bin_vy": np.stack([0.02 * t, t])}}
    rows = c4.analysis.rigid_body(out)["solid_replicas"]
    assert len(rows) == 1 and rows[0]["replica"] == 0  # the fluid replica is left out
    assert rows[0]["com_vy_end"] == pytest.approx(0.18)
    assert rows[0]["mean_bin_difference"] == pytest.approx(0.01)
    assert rows[0]["momentum_ratio"] == pytest.approx(2.0)  # slope 0.02 over 0.01
    dvy = np.array([[0.2, 0.1, 0.06, 0.01, 0.0], [1.0] * 5, [0.01] * 5])
    times = c4.analysis.relaxation_times(np.arange(5.0) + 100, dvy, [False, True, False], 100.0)
    assert times == [2.0, None, 0.0]  # last above 0.05 at t = 102; never above


def test_relaxation_compared_at_the_thesis_amplitudes(c4):
    ens = {"amplitude": [4.5e-3, 4.5e-3, 8e-3, 8e-3, 1e-2],
           "relaxation_time": [60.0, 70.0, 150.0, 200.0, None]}
    by = c4.analysis.relaxation_by_amplitude(ens)
    assert [r["F0"] for r in by] == [4.5e-3, 8e-3]  # 8.5e-3 was not run, 1e-2 is fluid
    assert by[0] == {"F0": 4.5e-3, "thesis": 33.0, "median": 65.0, "low": 60.0,
                     "high": 70.0, "replicas": 2}
    text = c4.rows.relaxation_verdict(ens, [0.001, 0.02])
    assert "(60-70, 2 of 2 seeds solid) vs 33, x1.97" in text and "vs 180, thesis inside" in text
    assert text.endswith("the solids move as one body (bins' drift difference <= 0.02 < 0.05)")
    assert "drift apart" in c4.rows.relaxation_verdict(ens, [0.2])
    assert c4.rows.relaxation_verdict({"amplitude": [1e-2], "relaxation_time": [None]},
                                      []) == "no solid replica at the thesis's F0"


def test_cubic_branch_recovers_the_inverse_fit(c4):
    dv = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 9.0])
    f = 0.01 - 0.02 * dv + 0.04 * dv**2 + 0.0 * dv**3
    ens = types.SimpleNamespace(delta_vy=dv, amplitude=f,
                                fluid=np.array([True] * 6 + [False]))
    fit = c4.analysis.cubic_branch(ens)
    assert fit["points"] == 6
    assert fit["coefficients_C3_to_C0"] == pytest.approx([0.0, 0.04, -0.02, 0.01], abs=1e-12)
    assert fit["delta_vy_at_F_min"] == pytest.approx(0.25, abs=1e-3)  # the parabola's vertex
    assert fit["F_min"] == pytest.approx(0.01 - 0.02**2 / (4 * 0.04))
    ens.fluid = np.array([True] * 4 + [False] * 3)
    assert c4.analysis.cubic_branch(ens) is None  # fewer than 5 fluid points


# --- the thesis's N, pooled -----------------------------------------------------------------
def test_pooled_thesis_n_pools_seeds_of_one_protocol(c4):
    a = c4.analysis
    assert a.thesis_n_more_runs(None) == []
    assert a.thesis_n_more_runs({"runs": [{"x": 1}]}) == [{"x": 1}]
    assert a.thesis_n_more_runs({"x": 1}) == [{"x": 1}]  # a file of one run
    proto = {"N": 508, "L": 18.0, "dwell": 1000.0, "wall_s": 1.0}
    runs = [dict(proto, F_s={"brackets": [bracket(0.007, 0.008)]},
                 F_f={"brackets": [bracket(0.01, 0.012)]}),
            dict(proto, F_s={"brackets": [bracket(0.008, 0.009), bracket(0.009, 0.010)]},
                 F_f={"brackets": [bracket(0.02, 0.022), bracket(0.03, 0.032)]}),
            dict(proto, F_s={"brackets": [bracket(0.007, 0.008)]}, up={"values": [0.01, 0.04]}),
            dict(proto, N=280, F_s={"brackets": [bracket(0.1, 0.2)]}),  # another N: not pooled
            dict(proto, F_s={"brackets": [bracket(0.1, 0.2)]}, wall_s=None)]
    del runs[-1]["wall_s"]  # still running: not pooled
    pooled = a.pooled_thesis_n(runs)
    assert pooled["seeds"] == 4 and pooled["F_s"]["value"] == pytest.approx(0.00825)
    assert pooled["F_f"]["seeds"] == 3 and pooled["F_f"]["value"] == pytest.approx(0.021)
    assert pooled["F_f_over_F_s"] == pytest.approx(0.021 / 0.00825)
    assert pooled["solid_up_to"] == [0.04]
    spread = pooled["F_f_seed_spread"]  # three melted seeds: the thesis's 0.0125 among them
    assert spread["n"] == 3 and spread["at_or_below"] == 1


# --- other stored-file readings -------------------------------------------------------------
def test_locality_comparison_ratios_and_errors(c4):
    q = {name: {"mean": [[1.0, 2.0]], "error": [[0.1, 0.2]]}
         for name in c4.analysis.LOCALITY_QUANTITIES}
    big = {name: {"mean": [[2.0, 2.0]], "error": [[0.2, 0.0]]}
           for name in c4.analysis.LOCALITY_QUANTITIES}
    small = {"L": 18.0, "fluid": [True], "delta_vy": [-1.8], "classes": q}
    large = {"L": 30.0, "fluid": [True], "delta_vy": [3.0], "classes": big}
    rows = c4.analysis.locality_comparison({"FL": [0.2], "runs": [large, small]})
    r = rows[0]["profile_temperature"]
    assert rows[0]["L"] == [18.0, 30.0] and rows[0]["delta_vy_over_L"] == pytest.approx([0.1, 0.1])
    assert r["ratio"] == pytest.approx([2.0, 1.0])
    assert r["error"] == pytest.approx([2.0 * math.hypot(0.1, 0.1), 0.1])
    small["fluid"] = [False]
    assert c4.analysis.locality_comparison({"FL": [0.2], "runs": [small, large]}) == [
        {"FL": 0.2, "both_fluid": False}]
    assert c4.analysis.locality_comparison({"FL": [0.2], "runs": [small]}) == []


def test_fluidization_protocols_and_wall_times(c4):
    flu = {"solid_at": 0.008, "ramps": {"step_sizes": [0.001, 0.003], "seeds": 1, "dwell": 250.0,
                                        "values": [[0.009, 0.011], [0.010, 0.014]],
                                        "fluid": [[True, False], [True, False]]}}
    rows = c4.analysis.fluidization_protocols({}, flu, [{}])
    assert rows[0] == {"protocol": "ramp, steps 0.001, dwell 250", "load_step": 0.001,
                       "dwell": 250.0, "seed": 0, "F_f": bracket(0.008, 0.009)}  # fluid at once
    assert rows[1] == {"protocol": "ramp, steps 0.003, dwell 250", "load_step": 0.003,
                       "dwell": 250.0, "seed": 0, "F_f": None, "solid_up_to": 0.014}
    tr = {"values": [9e-3, 1e-2, 1.1e-2], "solid_at": 8.8e-3, "dwell": 1000.0, "seeds": 5,
          "brackets": [bracket(9e-3, 1e-2), None], "F_f": {"value": 9.5e-3, "error": 5e-4}}
    up = c4.analysis.fluidization_protocols({}, {}, [tr])[0]
    assert "2 seed(s), 1 of them solid up to 0.011" in up["protocol"]  # brackets, not "seeds"
    assert math.isnan(c4.analysis.part_wall_s({}))
    assert c4.analysis.part_wall_s({"wall_s": 5.0, "points": [{"wall_s": 4.0},
                                                              {"wall_s": 3.0}]}) == 7.0


def test_thesis_up_values(c4):
    values = c4.loop.thesis_up_values(8.2e-3, 1.2e-2)
    assert values == pytest.approx([8.4e-3, 8.6e-3, 8.8e-3, 9.0e-3, 1e-2, 1.1e-2, 1.2e-2])
    # from above 9e-3 only the coarse steps, from the next whole 1e-3
    assert c4.loop.thesis_up_values(1.23e-2, 1.5e-2) == pytest.approx([1.3e-2, 1.4e-2, 1.5e-2])
    # a solid at 8.8e-3: one fine step lands on 9e-3 up to round-off (0.0088 + 0.0002 > 0.009)
    assert c4.loop.thesis_up_values(8.8e-3, 1.1e-2) == pytest.approx([9e-3, 1e-2, 1.1e-2])
    assert c4.loop.thesis_up_values(0.04, 0.03).size == 0  # the solid above the top


# --- settings and the table -----------------------------------------------------------------
def test_settings_files_have_every_key_of_its_kind(c4):
    common = c4.common
    keys = {k for ks in common.SETTING_KINDS.values() for k in ks}
    for name in common.SETTING_NAMES:
        s = common.load_setting(name)
        assert set(s) == keys
        assert isinstance(s["dt"], float) and isinstance(s["seeds"], int)
        assert isinstance(s["jump_dt_amplitudes"], list)  # compared with a list from JSON
    # numpy releases differ in logspace's last bit (1e-05 against 9.999999999999999e-06)
    assert common.load_setting("full")["dry_amplitudes"] == pytest.approx(
        list(np.logspace(-5, 0, 16)), rel=1e-14)
    assert common.load_setting("quick")["sizes_dwell_checks"][4] == [30.0, 1000.0, 1.3, 1]
    assert common.setting_values(None) == {} and common.setting_values("other") == {}
    with pytest.raises(common.SettingsError, match="no setting 'other'"):
        common.load_setting("other")


def test_settings_refuse_unknown_missing_and_wrong_kinds(c4, tmp_path):
    common = c4.common
    good = dict(common.load_setting("tiny"))
    with pytest.raises(common.SettingsError, match="unknown key.*'dwel'"):
        common.check_setting({**good, "dwel": 1.0}, "x.toml")
    with pytest.raises(common.SettingsError, match="missing key.*'phase_factor'"):
        common.check_setting({k: v for k, v in good.items() if k != "phase_factor"}, "x.toml")
    with pytest.raises(common.SettingsError, match="seeds must be an integer, not 1.0"):
        common.check_setting({**good, "seeds": 1.0}, "x.toml")
    with pytest.raises(common.SettingsError, match="dt must be a float"):
        common.check_setting({**good, "dt": 1}, "x.toml")
    with pytest.raises(common.SettingsError, match="sizes_dwell_checks"):
        common.check_setting({**good, "sizes_dwell_checks": [[10.0, 20.0]]}, "x.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("phi = 0.7\nL = [\n")
    with pytest.raises(common.SettingsError, match="not TOML"):
        common.read_setting(str(bad))


def test_claim_order(c4):
    rows = ["| 10. e |", "| 4b. b |", "| 9b. d |", "| 4. a |", "| 9. c |", "| 4c. x |"]
    assert sorted(rows, key=c4.rows.claim_order) == [
        "| 4. a |", "| 4b. b |", "| 4c. x |", "| 9. c |", "| 9b. d |", "| 10. e |"]
    assert c4.rows.readme_rows({}, {}) == []  # no part run: no row


def test_stretched_fraction_ordering_verdict(c4):
    v = c4.rows.stretched_verdict
    assert v([0.69, 0.77], [0.001, 0.001], [False, True]).startswith("fluid > solid as claimed")
    assert v([0.69, 0.70], [0.01, 0.01], [False, True]).startswith("fluid > solid not resolved")
    assert v([0.77, 0.69], [0.001, 0.001], [False, True]).startswith("fluid < solid")
    assert v([0.7], [0.01], [True]) == "needs a fluid and a solid state"
    assert v([0.77, 0.69], [0.0, 0.0], [False, True]).startswith("fluid < solid")  # no errors


def test_load_step_ordering_counts_pairs_at_one_dwell(c4):
    protos = [
        {"protocol": "loop", "F_f": None, "solid_up_to": 0.028, "load_step": 5e-4, "dwell": 250},
        {"protocol": "ramp", "F_f": None, "solid_up_to": 0.020, "load_step": 1e-3, "dwell": 250},
        {"protocol": "ramp", "F_f": bracket(0.017, 0.020), "load_step": 3e-3, "dwell": 250},
        {"protocol": "jump", "F_f": {"value": 0.01875, "error": 0.00125}, "jump": True,
         "dwell": 250},
        {"protocol": "thesis", "F_f": bracket(0.023, 0.024), "dwell": 1000}]  # no load step
    counts = c4.analysis.load_step_ordering(protos)
    # held-held and the two overlapping melts are open; the other four melt lower
    assert counts == {"lower": 4, "higher": 0, "open": 2}
    assert "F_f depends on the protocol" in c4.rows.load_step_verdict(counts)
    rising = c4.analysis.load_step_ordering([
        {"F_f": bracket(0.010, 0.011), "load_step": 1e-3, "dwell": 250},
        {"F_f": bracket(0.015, 0.016), "load_step": 3e-3, "dwell": 250}])
    assert rising == {"lower": 0, "higher": 1, "open": 0}
    assert "depends" not in c4.rows.load_step_verdict(rising)
    # ramps of different seeds are not paired; a jump that melted nothing held to its top
    seeds = c4.analysis.load_step_ordering([
        {"F_f": bracket(0.010, 0.011), "load_step": 1e-3, "dwell": 250, "seed": 0},
        {"F_f": bracket(0.015, 0.016), "load_step": 3e-3, "dwell": 250, "seed": 1},
        {"F_f": None, "solid_up_to": 0.02, "jump": True, "dwell": 250}])
    assert seeds == {"lower": 0, "higher": 2, "open": 0}


def test_energy_mismatch_wandering_and_resolution(c4):
    span = np.arange(1.0, 301.0)
    falling = 1.0 / span                                   # bounded stored energy: 1 / T
    wandering = 0.01 * np.sin(span / 10.0)                 # crosses zero every ~31 units
    solid = np.ones_like(span)
    energy = {"span": span, "relative_difference_by_span": np.stack([falling, wandering,
                                                                     solid]).T,
              "fluid": [True, True, False]}
    w = c4.analysis.mismatch_wandering(energy)
    assert w["sign_changes"][0] == 0 and w["sign_changes"][1] == 6  # over T >= 100
    assert c4.analysis.mismatch_wandering(dict(energy, span=span / 10)) is None  # T < 30
    ens = {"fluid": [True, True, False], "power_mismatch": [0.01, 0.5, 1.0],
           "power_mismatch_error": [0.02, 0.1, 0.1]}
    res = c4.analysis.mismatch_resolution(ens)
    assert res["replicas"] == 2 and res["within_2_sigma"] == 1 and res["positive"] == 2
    assert res["median_error"] == pytest.approx(0.06)
    w1, w2 = 1 / 0.02 ** 2, 1 / 0.1 ** 2
    assert res["pooled_mean"] == pytest.approx((w1 * 0.01 + w2 * 0.5) / (w1 + w2))
    assert res["pooled_error"] == pytest.approx((w1 + w2) ** -0.5)
    assert c4.analysis.mismatch_resolution({"fluid": [False]}) is None


def test_viscosity_within_run_text(c4):
    text = c4.rows._within_run_text
    assert "shallower" in text({"exponent_by_run": [-0.7, -0.8], "exponent_error_from_runs":
                                0.02}, -1.0)
    assert "agree" in text({"exponent_by_run": [-0.98, -1.0], "exponent_error_from_runs": 0.02},
                           -1.0)
    assert text({"exponent_by_run": [-0.9], "exponent_error_from_runs": None}, -1.0) == ""
