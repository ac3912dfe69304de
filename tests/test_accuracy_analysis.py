"""The accuracy study's analysis helpers (experiments/accuracy_study/analysis.py) on synthetic
rows (no simulation): the dt for an energy-error target and the wall time to reach an error."""

import math
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def analysis():
    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    from accuracy_study import analysis

    return analysis


def rows(dts, order=2.0, prefactor=1.0):
    return [{"dt": dt, "relative_energy_error": prefactor * dt**order} for dt in dts]


def test_dt_for_error_interpolates_a_power_law(analysis):
    dt, how = analysis.dt_for_error(rows([1e-3, 2e-3, 4e-3, 8e-3]), 1e-5)
    assert how == "interpolated" and dt == pytest.approx(math.sqrt(1e-5), rel=1e-12)


def test_dt_for_error_extrapolates_below_the_finest_dt(analysis):
    dt, how = analysis.dt_for_error(rows([1e-3, 2e-3, 4e-3]), 1e-8)
    assert how == "extrapolated" and dt == pytest.approx(1e-4, rel=1e-9)


def test_dt_for_error_extrapolates_at_most_sixteen_times_below_the_finest_dt(analysis):
    # two noisy finest points with a slope of 0.37 once gave dt = 3.3e-10 for a 1e-6 error,
    # 5e5 times below the finest dt measured (the spring at A = 1e3)
    noisy = [{"dt": 1.67e-4, "relative_energy_error": 8.5e-5},
             {"dt": 3.34e-4, "relative_energy_error": 1.1e-4},
             {"dt": 6.68e-4, "relative_energy_error": 2.2e-4}]
    dt, how = analysis.dt_for_error(noisy, 1e-6)
    assert math.isnan(dt) and how == "not within 16x below the finest dt (0.00017, error 8.5e-05)"
    dt, how = analysis.dt_for_error(rows([1e-3, 2e-3]), 1e-3 ** 2 / 15.9 ** 2)
    assert how == "extrapolated" and dt == pytest.approx(1e-3 / 15.9, rel=1e-9)


def test_dt_for_error_when_the_guard_is_already_accurate(analysis):
    dt, how = analysis.dt_for_error(rows([1e-3, 2e-3, 4e-3]), 1.0)
    assert (dt, how) == (4e-3, ">=")


def test_dt_for_error_refuses_to_extrapolate_what_does_not_converge(analysis):
    flat = [{"dt": dt, "relative_energy_error": 0.1} for dt in (1e-3, 2e-3, 4e-3)]
    dt, how = analysis.dt_for_error(flat, 1e-6)
    assert math.isnan(dt) and how == "error does not fall with dt"


def test_dt_for_error_without_contacts_or_with_one_distinct_dt(analysis):
    zero = [{"dt": dt, "relative_energy_error": 0.0} for dt in (1e-3, 2e-3)]
    assert analysis.dt_for_error(zero, 1e-6)[1] == "no contact in the run (error 0)"
    # two fractions of the guard rounded to one dt: no slope to extrapolate with (this once
    # divided by zero)
    same = [{"dt": 1.2e-3, "relative_energy_error": 1e-3},
            {"dt": 1.2e-3, "relative_energy_error": 2e-3}]
    dt, how = analysis.dt_for_error(same, 1e-6)
    assert math.isnan(dt) and how == "one time step measured"
    # with a third dt, the duplicate counts once, at its larger error
    three = same + [{"dt": 2.4e-3, "relative_energy_error": 8e-3}]
    dt, how = analysis.dt_for_error(three, 1e-5)
    assert how == "extrapolated" and dt == pytest.approx(1.2e-3 * (1e-5 / 2e-3) ** 0.5)


def test_wall_to_reach(analysis):
    pts = [{"wall_seconds": 1.0, "err": 1e-2}, {"wall_seconds": 10.0, "err": 1e-4},
           {"wall_seconds": 100.0, "err": math.nan}]
    assert analysis.wall_to_reach(pts, "err", 1e-3) == pytest.approx(10**0.5)
    assert analysis.wall_to_reach(pts, "err", 1e-1) == 1.0
    assert math.isnan(analysis.wall_to_reach(pts, "err", 1e-6))


def test_power_law_slope_and_its_error(analysis):
    slope, error, n = analysis.power_law_slope([1e-3, 2e-3, 4e-3, 8e-3], [1e-6, 4e-6, 16e-6, 64e-6])
    assert (n, slope) == (4, pytest.approx(2.0, rel=1e-12)) and error < 1e-10
    # scatter about the line gives the textbook standard error of a least-squares slope
    x = [1.0, 2.0, 4.0, 8.0]
    y = [1.0, 2.0 * 1.1, 4.0 / 1.1, 8.0]
    slope, error, n = analysis.power_law_slope(x, y)
    lx, ly = [math.log(v) for v in x], [math.log(v) for v in y]
    mx = sum(lx) / 4
    sxx = sum((v - mx) ** 2 for v in lx)
    b = sum((u - mx) * v for u, v in zip(lx, ly, strict=True)) / sxx
    a = sum(ly) / 4 - b * mx
    s2 = sum((v - a - b * u) ** 2 for u, v in zip(lx, ly, strict=True)) / 2
    assert slope == pytest.approx(b, rel=1e-12) and error == pytest.approx(math.sqrt(s2 / sxx))
    # non-finite (unstable) points are left out and counted out
    assert analysis.power_law_slope([1.0, 2.0, 4.0], [1.0, float("nan"), 16.0])[2] == 2

