"""Fits and statistics of the chapter-3 numbers (pure functions of the stored JSON, unit-tested
in tests/test_chapter3_analysis.py): weighted lines, deviations in sigmas and from brackets, the
autocorrelation's decay, when a flow reached its steady level, the drift profile's fits."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402


def sigmas(value: float, error: float, thesis: float) -> str:
    """The deviation from the thesis in units of our error."""
    return f"{value - thesis:+.3g} ({(value - thesis) / error:+.1f} sigma)" if error else "-"


def poisson_verdict(fano: float, samples: int, correlation_steps: int | None) -> str:
    """N_LB against a Poisson count (variance / mean = 1): the variance-to-mean ratio's error
    from the effective number of independent samples, samples / (2 x the 1/e correlation
    steps) (a Gaussian count's sample variance has relative error sqrt(2 / n))."""
    if not correlation_steps:
        return "correlation time not measured, so the ratio's error is not known"
    independent = samples / (2.0 * correlation_steps)
    error = fano * math.sqrt(2.0 / independent)
    z = (fano - 1.0) / error
    return (f"variance / mean {fano:.3g} +- {error:.2g} ({independent:.0f} independent samples):"
            f" {z:+.1f} sigma from Poisson, "
            + ("Poisson within 2 sigma" if abs(z) <= 2 else
               "narrower than Poisson" if z < 0 else "wider than Poisson"))


def bracket_deviation(b, thesis: float, name: str = "", unit: str = "") -> str:
    """A bracket's (midpoint, half width) against the thesis's value: the deviation where it
    lies outside the bracket, else "within the bracket" (prefixed with ``name``)."""
    prefix = f"{name} " if name else ""
    if abs(b[0] - thesis) > b[1]:
        return f"{prefix}{b[0] - thesis:+.3g}{unit}, beyond the bracket"
    return f"{prefix}within the bracket"


def acf_decay(acf) -> dict | None:
    """The e-folding lag of an autocorrelation from an exponential fitted to lags 1.. where it
    is positive: log(acf) = -lag / tau, least squares through the origin, with the standard
    error of tau from the residuals; None with fewer than 3 usable lags."""
    a = np.asarray(acf, float)
    lags = np.arange(len(a))
    # only the lags before the first non-positive value (the noise after a zero crossing would
    # pull tau down); the error treats neighbouring lags as independent, so it is a lower bound
    stop = int(np.argmax(a <= 0)) if np.any(a <= 0) else len(a)
    use = (lags > 0) & (lags < stop)
    if use.sum() < 3:
        return None
    x, y = lags[use], np.log(a[use])
    rate = -float(np.sum(x * y) / np.sum(x * x))
    resid = y + rate * x
    err = float(np.sqrt(np.sum(resid**2) / (len(x) - 1) / np.sum(x * x)))
    return dict(steps=1 / rate, error=err / rate**2, lags=int(use.sum()),
                extrapolated=bool(a[-1] > math.exp(-1)))


def weighted_line(x, y, err) -> dict:
    """y = slope (x - offset) by weighted least squares (weights 1 / err^2): slope, offset and
    their standard errors (first-order propagation for offset = -intercept / slope), scaled by
    sqrt(chi2 per degree of freedom) where the residuals exceed the errors."""
    x, y, w = np.asarray(x, float), np.asarray(y, float), 1 / np.asarray(err, float) ** 2
    sw, sx, sy = w.sum(), (w * x).sum(), (w * y).sum()
    sxx, sxy = (w * x * x).sum(), (w * x * y).sum()
    det = sw * sxx - sx * sx
    slope, intercept = (sw * sxy - sx * sy) / det, (sxx * sy - sx * sxy) / det
    var_slope, var_icpt, cov = sw / det, sxx / det, -sx / det
    var_offset = (var_icpt / slope**2 + intercept**2 * var_slope / slope**4
                  - 2 * intercept * cov / slope**3)
    chi2 = float(np.sum(w * (y - slope * x - intercept) ** 2)) / max(len(x) - 2, 1)
    # errors scaled by the residual scatter where it exceeds the points' errors
    scale = max(chi2, 1.0) ** 0.5 if len(x) > 2 else 1.0
    return dict(slope=float(slope), slope_error=float(var_slope**0.5 * scale),
                offset_H=float(-intercept / slope),
                offset_H_error=float(max(var_offset, 0.0) ** 0.5 * scale), points=len(x),
                chi2_per_dof=chi2)


def power_law(x, y, err) -> dict:
    """y = c x^k by a weighted line through (log x, log y) (errors err / y): the exponent k
    with its standard error (scaled by sqrt(chi2 per dof) where the residuals exceed the
    errors), over how many points, and chi2 per degree of freedom."""
    x, y, err = (np.asarray(a, float) for a in (x, y, err))
    fit = weighted_line(np.log(x), np.log(y), err / y)
    return dict(exponent=fit["slope"], exponent_error=fit["slope_error"], points=fit["points"],
                chi2_per_dof=fit["chi2_per_dof"])


def line_fit(runs: list[dict]) -> dict:
    """V = (2K/m)^0.5 against H, weighted by each point's error (the scatter of its late
    window means over sqrt(windows), propagated to V): slope, offset H_0 (V = slope (H - H_0))
    and their standard errors, over how many points."""
    h = np.array([r["H"] for r in runs])
    v = np.array([r["late"]["V_from_K"] for r in runs])
    err = []
    for r in runs:
        late = np.asarray(r["kinetic_energy_per_disk"])[-r["late_windows"]:]
        sigma_k = np.std(late, ddof=1) / np.sqrt(len(late))
        err.append(sigma_k / (r["mean_mass"] * r["late"]["V_from_K"]))
    return weighted_line(h, v, err) | dict(V=v.tolist(), V_error=[float(e) for e in err])


def profile_fits(r: dict) -> dict:
    """The late drift profile v_x(y) of one height (bins above the floor, y >= 1, with disks)
    fitted by weighted least squares as a quadratic a + b y + c y^2 (the thesis's Fig. 3.2)
    and as Bagnold's a + b y^1.5: coefficients and chi^2 per degree of freedom of each; the
    bulk area fraction and T_G (bins between 2 and H - 2: their mean and relative spread)."""
    prof = r["late_profiles"]
    v = np.asarray(prof["profile_velocity"]["mean"], float)[:, 0]
    ev = np.asarray(prof["profile_velocity"]["error"], float)[:, 0]
    y = np.arange(len(v)) + 0.5
    phi = np.asarray(prof["profile_area_fraction"]["mean"], float)
    phi = phi[:, 0] if phi.ndim > 1 else phi
    tg = np.asarray(prof["profile_temperature"]["mean"], float)
    use = (y >= 1.0) & np.isfinite(v) & np.isfinite(ev) & (ev > 0)
    out = {}
    for name, columns in (("quadratic", lambda t: [np.ones_like(t), t, t * t]),
                          ("bagnold", lambda t: [np.ones_like(t), t**1.5])):
        a = np.stack(columns(y[use]), 1)
        w = 1 / ev[use] ** 2
        cov = np.linalg.inv(a.T @ (w[:, None] * a))
        coef = cov @ (a.T @ (w * v[use]))
        chi2 = float(np.sum(w * (v[use] - a @ coef) ** 2)) / max(int(use.sum()) - len(coef), 1)
        out[name] = dict(coefficients=coef.tolist(), errors=np.sqrt(np.diag(cov)).tolist(),
                         chi2_per_dof=chi2, points=int(use.sum()))
    bulk = (y > 2.0) & (y < r["H"] - 2.0)
    out.update(mean_drift=float(np.mean(v[use])), bulk_area_fraction=float(np.nanmean(phi[bulk])),
               bulk_area_fraction_spread=float(np.nanstd(phi[bulk]) / np.nanmean(phi[bulk])),
               bulk_T_G=float(np.nanmean(tg[bulk])),
               bulk_T_G_spread=float(np.nanstd(tg[bulk]) / np.nanmean(tg[bulk])))
    return out


def steady_from(r: dict) -> dict | None:
    """When K per disk reached its steady level: the end of the first window whose mean
    reaches the second half's mean (first passage from below: the flow starts at rest), as a
    time and as ruptures per disk (t' of eq. 3.1, summed over the windows up to it); None
    where it never does."""
    t = np.asarray(r["time"], float)
    k = np.asarray(r["kinetic_energy_per_disk"], float)
    rate = np.asarray(r["rupture_rate"], float)
    width = t[1] - t[0] if len(t) > 1 else 0.0
    late = k[t > t[-1] / 2]
    if len(late) < 3:
        return None
    reached = np.nonzero(k >= late.mean())[0]
    if not reached.size:
        return None
    i = int(reached[0])
    return dict(time=float(t[i]), ruptures_per_disk=float(np.sum(rate[:i + 1]) * width))
