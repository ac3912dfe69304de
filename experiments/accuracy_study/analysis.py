"""Pure functions of the measured rows: the dt at which the relative energy error reaches a
target, the wall time at which the trajectory error falls to one, and the time-step columns
of a table row."""

from __future__ import annotations

import math

import numpy as np

from .common import TARGETS

EXTRAPOLATION_LIMIT = 16  # how far below its finest measured dt a row may extrapolate


def dt_for_error(rows, target: float) -> tuple[float, str]:
    """dt at which the measured relative energy error reaches ``target``: log-log interpolation
    between measured points; "extrapolated" below the finest dt (slope of the two finest points,
    at most ``EXTRAPOLATION_LIMIT`` times below it);
    ">=" when even the largest measured dt (the guard's) is more accurate than the target."""
    measured = {}
    for r in rows:
        e = r["relative_energy_error"]
        if np.isfinite(e) and e > 0:
            # a dt measured twice (fractions of the guard rounded to the same step) counts once,
            # with the larger error
            measured[r["dt"]] = max(e, measured.get(r["dt"], 0.0))
    pts = sorted(measured.items())
    if not pts:
        return math.nan, "no contact in the run (error 0)"
    if len(pts) < 2:
        return math.nan, "one time step measured"
    if pts[-1][1] <= target:
        return pts[-1][0], ">="
    for (d0, e0), (d1, e1) in zip(pts, pts[1:], strict=False):
        if e0 <= target <= e1:
            f = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(d0) + f * (math.log(d1) - math.log(d0))), "interpolated"
    (d0, e0), (d1, e1) = pts[0], pts[1]
    slope = (math.log(e1) - math.log(e0)) / (math.log(d1) - math.log(d0))
    if slope <= 0.2:
        return math.nan, "error does not fall with dt"
    dt = math.exp(math.log(d0) + (math.log(target) - math.log(e0)) / slope)
    if dt < d0 / EXTRAPOLATION_LIMIT:
        # a shallow slope between two noisy points carried over decades says nothing
        return math.nan, (f"not within {EXTRAPOLATION_LIMIT}x below the finest dt "
                          f"({d0:.2g}, error {e0:.2g})")
    return dt, "extrapolated"


def add_time_steps(row: dict, runs) -> None:
    """The row's dt for each target error (and how it was found) from its measured ``runs``,
    and the cost per 1000 disks and unit of simulated time at that dt."""
    for target in TARGETS:
        dt, how = dt_for_error(runs, target)
        row[f"dt_for_{target:g}"] = dt
        row[f"dt_for_{target:g}_how"] = how
        row[f"cost_us_per_1000_disks_per_unit_time_{target:g}"] = (
            row["cost_us_per_1000_disk_steps"] / dt)


def wall_to_reach(rows, key: str, target: float) -> float:
    """Wall time at which the error ``key`` first falls to ``target`` (log-log interpolation
    between measured points; nan if never reached)."""
    pts = sorted(
        (r["wall_seconds"], r[key])
        for r in rows
        if np.isfinite(r.get(key, np.nan)) and np.isfinite(r["wall_seconds"])
    )
    for (w0, e0), (w1, e1) in zip(pts, pts[1:], strict=False):
        if e1 <= target <= e0 and e0 > 0 and e1 > 0 and e0 != e1:
            f = (math.log(e0) - math.log(target)) / (math.log(e0) - math.log(e1))
            return math.exp(math.log(w0) + f * (math.log(w1) - math.log(w0)))
    if pts and pts[0][1] <= target:
        return pts[0][0]
    return math.nan


def power_law_slope(x, y) -> tuple[float, float, int]:
    """(exponent, its standard error, points) of the least-squares line through log y against
    log x over the finite positive points (the error from the residuals; nan below 3 points)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = (x > 0) & (y > 0) & np.isfinite(y)
    n = int(keep.sum())
    if n < 2:
        return math.nan, math.nan, n
    lx, ly = np.log(x[keep]), np.log(y[keep])
    slope, intercept = np.polyfit(lx, ly, 1)
    if n < 3:
        return float(slope), math.nan, n
    residual = ly - (slope * lx + intercept)
    error = math.sqrt(float(residual @ residual) / (n - 2) / float(np.sum((lx - lx.mean()) ** 2)))
    return float(slope), error, n

