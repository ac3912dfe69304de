"""Fits and statistics of the chapter-4 numbers, pure functions of the parts' JSON (or of
arrays), unit-tested in tests/test_chapter4_analysis.py: brackets and their seed means, the
fits (the dry power law's steady points, the viscosity collapse, F_s = a / L), the solid's
rigid-body drift, the stress checks of eq. 4.6 and the momentum balance, the pooled thesis_n
seeds, the quasi-static xi, deviations and their 2-sigma verdicts."""

from __future__ import annotations

import math

import numpy as np

from wetjax import driven_box as box

# Thesis values (chapter 4 and thesis-results.md) the parts compare with.
THESIS = {"F_c": 8.75e-3, "F_s": 8.1e-3, "F_s_error": 0.1e-3, "F_f": 1.25e-2,
          "F_f_error": 0.05e-2, "F_f_over_F_s": 1.54, "dry_prefactor": 9.24,
          "dry_exponent": 0.64, "xi": 0.74, "xi_error": 0.03, "FsL_070": 0.148,
          "FsL_082": 0.46, "energy_balance": 5.4e-4,
          "stretched_fluid": 0.38, "stretched_solid": 0.24, "bridges_solid": 4.0,
          # Fig. 4.6: the solid is reached after Delta t_relax ~ {33, 180, 180} at these F0
          "relaxation_time": {4.5e-3: 33.0, 8e-3: 180.0, 8.5e-3: 180.0}}

STEADY_POWER = 0.1  # a dry point is steady where |P_in - P_out| <= STEADY_POWER P_in

THESIS_DWELL = 1000.0  # the thesis's dwell per ramp plateau (section 4.4)

# the thesis's up leg (section 4.4, Figs. 4.24-4.25): fine steps up to 9e-3, then 1e-3
THESIS_UP = {"fine_step": 2e-4, "fine_until": 9e-3, "coarse_step": 1e-3, "coarse_from": 1e-2}

TOLERANCES = (0.0, 5e-4, 1e-3, 2e-3)  # separations beyond which a bridge counts as stretched

# the profiles the locality part compares by class of local stress, and their names
LOCALITY_QUANTITIES = {"profile_temperature": "T_G", "profile_shear_rate": "shear rate",
                       "profile_bridges": "bridges per disk",
                       "profile_rupture_rate": "rupture rate"}


def jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, box.Bracket):
        return {"low": x.low, "high": x.high, "value": x.value, "error": x.error}
    raise TypeError(type(x))


def brackets_json(brackets) -> list:
    return [None if b is None else jsonable(b) for b in brackets]


def as_bracket(b) -> dict | None:
    """A bracket read back from JSON: {low, high, value, error} (a bare [low, high] pair, as
    a NamedTuple serialises, is accepted)."""
    if b is None or isinstance(b, dict):
        return b
    return jsonable(box.Bracket(float(b[0]), float(b[1])))


def combine(brackets) -> dict:
    """Seeds' brackets: the mean of their midpoints, error = the larger of the mean half width
    and the standard error of the midpoints."""
    mids = np.array([b.value for b in brackets])
    half = np.mean([b.error for b in brackets])
    spread = mids.std(ddof=1) / math.sqrt(len(mids)) if len(mids) > 1 else 0.0
    return {"value": float(mids.mean()), "error": float(max(half, spread)),
            "seeds": len(brackets), "brackets": brackets_json(brackets)}


def rigid_body(out: dict) -> dict:
    """Section 4.2.1: a finite solid drifts as a rigid body, pushed by the imbalance of the drive.
    Per solid replica over the late windows: the centre-of-mass drift at the end, the largest
    late mean of drift in the first bin - drift in the central bin (Delta v_y; single 5-unit
    windows fluctuate by ~0.1: the undamped solid keeps vibrating), and the slope of
    the centre-of-mass velocity over the mean net drive force per mass (1 by momentum
    conservation in any state: a check of the books, not of rigidity)."""
    tr = out["transient"]
    t = np.asarray(tr["time"])
    late = t >= out["late_from"]
    solid = ~np.asarray(out["fluid"], bool)
    com = np.asarray(tr["com_vy"])[:, late]
    acc = np.asarray(tr["body_acceleration_y"])[:, late]
    dv = (np.asarray(tr["first_bin_vy"]) - np.asarray(tr["central_bin_vy"]))[:, late]
    slope = np.polyfit(t[late], com.T, 1)[0]
    rows = [{"replica": int(k), "com_vy_end": float(com[k, -1]),
             "mean_bin_difference": float(dv[k].mean()),
             "window_std_bin_difference": float(dv[k].std()),
             "momentum_ratio": float(slope[k] / acc[k].mean())}
            for k in np.nonzero(solid)[0]]
    return {"solid_replicas": rows}


def relaxation_times(t, dvy, fluid, t2) -> list:
    """Per solid replica the time after switch-on at which |Delta v_y| last exceeds the
    criterion's threshold (the thesis's Delta t_relax of Fig. 4.6); None for fluid ones."""
    out = []
    for k in range(dvy.shape[0]):
        if fluid[k]:
            out.append(None)
            continue
        above = np.nonzero(np.abs(dvy[k]) > box.CRITERION.threshold)[0]
        out.append(float(t[above[-1]] - t2) if above.size else 0.0)
    return out


def relaxation_by_amplitude(ens) -> list[dict]:
    """The relaxation times of the solid replicas at each of the thesis's Fig. 4.6
    amplitudes the ensemble ran: median, range and count over seeds, beside the thesis's."""
    amp = np.asarray(ens["amplitude"])
    rel = ens["relaxation_time"]
    out = []
    for f0, thesis in THESIS["relaxation_time"].items():
        v = [rel[i] for i in np.nonzero(np.isclose(amp, f0))[0] if rel[i] is not None]
        if v:
            out.append({"F0": f0, "thesis": thesis, "median": float(np.median(v)),
                        "low": float(min(v)), "high": float(max(v)), "replicas": len(v)})
    return out


def cubic_branch(ens) -> dict | None:
    """The thesis's inverse fit F0 = C0 + C1 dv + C2 dv^2 + C3 dv^3 of the fluid branch; its
    minimum over the branch's range is the solidification point of the fit."""
    fl = ens.fluid
    if fl.sum() < 5:
        return None
    dv, f = ens.delta_vy[fl], ens.amplitude[fl]
    c = np.polyfit(dv, f, 3)
    grid = np.linspace(0, dv.max(), 2001)
    fit = np.polyval(c, grid)
    k = int(np.argmin(fit))
    return {"coefficients_C3_to_C0": c, "F_min": float(fit[k]), "delta_vy_at_F_min":
            float(grid[k]), "points": int(fl.sum())}


def dry_fit(out: dict) -> None:
    """Fit eq. 4.4 over the steady points only: injected and dissipated power agree within
    STEADY_POWER (relative) over the late windows. Below F0 ~ 1e-3 the quick runs are not
    steady: the disks of a packing below jamming accelerate freely until they collide, and the
    damping of eq. 4.3 acts only on overlapping pairs."""
    amp = np.asarray(out["amplitude"], float)
    p_in, p_out = (np.asarray(out[k], float) for k in ("power_injected", "power_dissipated"))
    steady = np.abs(p_in - p_out) <= STEADY_POWER * np.abs(p_in)
    out["steady"] = steady
    out["steady_criterion"] = f"|P_in - P_out| <= {STEADY_POWER} P_in over the late windows"
    dv, err = np.abs(np.asarray(out["delta_vy"])), np.asarray(out["delta_vy_error"])
    if int(steady.sum()) < 3:  # the tiny setting's short runs: too few steady amplitudes
        out["fit"] = None
        out["fit_reason"] = f"{int(steady.sum())} steady points (a power law needs 3)"
        return
    out["fit"] = box.power_law(amp[steady], dv[steady], err[steady])._asdict()


def dry_checks_analysis(out: dict) -> dict:
    """Per case, Delta v_y over seed 0's (mean over the amplitudes); the seeds' spread of the
    prefactor; the log-slope of Delta v_y in the damping and the damping factor it would take
    to reach 9.24 from seed 0's prefactor."""
    cases = out["cases"]
    base = np.abs(np.asarray(cases[0]["delta_vy"], float))
    amp = np.asarray(out["amplitude"], float)
    res = {"over_seed_0": {c["label"]: float(np.mean(np.abs(np.asarray(c["delta_vy"])) / base))
                           for c in cases[1:]}}
    seeds = [c for c in cases if c["kind"] == "seed"]
    # each seed's prefactor at the thesis's exponent (mean over the amplitudes)
    pref = np.array([np.mean(np.abs(np.asarray(c["delta_vy"])) / amp**0.64) for c in seeds])
    res["prefactor_by_seed"] = pref.tolist()
    res["prefactor_seed_mean"] = float(pref.mean())
    res["prefactor_seed_error"] = float(pref.std(ddof=1) / np.sqrt(len(pref))) \
        if len(pref) > 1 else None
    damp = [c for c in cases if c["kind"] == "damping"]
    if damp:
        x = np.log([1.0] + [c["value"] for c in damp])
        y = np.log([float(np.mean(base / amp**0.64))]
                   + [float(np.mean(np.abs(np.asarray(c["delta_vy"])) / amp**0.64))
                      for c in damp])
        slope = float(np.polyfit(x, y, 1)[0])
        res["damping_log_slope"] = slope
        # Delta v_y ~ damping^slope: the factor that takes seed 0's prefactor to 9.24
        res["damping_for_thesis_prefactor"] = float(
            (9.24 / np.exp(y[0])) ** (1.0 / slope)) if slope != 0 else None
    return res


def thesis_n_more_runs(stored: dict | None) -> list[dict]:
    """The per-seed runs of a thesis_n_more file (its ``runs``, or the file itself if it is
    one run)."""
    if not stored:
        return []
    return list(stored["runs"]) if "runs" in stored else [stored]


def pooled_thesis_n(runs: list[dict]) -> dict:
    """thesis_n and thesis_n_more as one measurement: every seed's F_s and F_f bracket pooled
    by ``combine`` (runs of another N, L or dwell are not pooled: the first run's count)."""
    runs = [r for r in runs if r.get("F_s") and "wall_s" in r]  # finished runs only
    if not runs:
        return {}
    first = runs[0]
    same = [r for r in runs if all(r.get(k) == first.get(k) for k in ("N", "L", "dwell"))]
    pooled = dict(first)
    fs = [box.Bracket(b["low"], b["high"]) for r in same for b in r["F_s"]["brackets"]]
    pooled["F_s"] = combine(fs)
    pooled["seeds"] = len(fs)
    ff = [box.Bracket(b["low"], b["high"]) for r in same if r.get("F_f")
          for b in r["F_f"]["brackets"]]
    # a run whose up leg ended solid: its top plateau is a lower bound of that seed's F_f
    pooled["solid_up_to"] = [float(np.max(r["up"]["values"])) for r in same
                             if not r.get("F_f") and r.get("up")]
    pooled.pop("F_f", None)
    pooled.pop("F_f_over_F_s", None)
    if ff:
        pooled["F_f"] = combine(ff)
        pooled["F_f_over_F_s"] = pooled["F_f"]["value"] / pooled["F_s"]["value"]
        if len(ff) >= 3:  # where the thesis's one loop lies in our seeds' spread
            pooled["F_f_seed_spread"] = box.seed_spread([b.value for b in ff],
                                                        THESIS["F_f"])._asdict()
    return pooled


def statics_summary(out: dict) -> None:
    """xi_gradient: the seed mean of the implicit d ln F / d ln S_c at S_c = 0.01; xi_secant:
    the slope of the seed-averaged ln F over the S_c grid (seeds with every S_c)."""
    pts = [p for p in out["points"] if "error" not in p]
    local = np.array([p["log_slope"] for p in pts if abs(p["rupture_separation"] - 0.01)
                      < 1e-12])
    if local.size:
        out["xi_gradient"] = {
            "value": float(local.mean()),
            "error": float(local.std(ddof=1) / math.sqrt(local.size)) if local.size > 1
            else None, "at_rupture_separation": 0.01, "seeds": int(local.size),
            "mechanisms": [p["mechanism"] for p in pts
                           if abs(p["rupture_separation"] - 0.01) < 1e-12],
            "FL": [p["FL"] for p in pts if abs(p["rupture_separation"] - 0.01) < 1e-12]}
    scs = sorted(set(float(x) for x in out["rupture_separations"]))
    seeds = sorted({p["seed"] for p in pts})
    full = [r for r in seeds if len({p["rupture_separation"] for p in pts
                                     if p["seed"] == r}) == len(scs)]
    if len(scs) > 1 and full:
        logf = [[math.log(next(p["threshold"] for p in pts if p["seed"] == r
                               and p["rupture_separation"] == sc)) for sc in scs] for r in full]
        out["xi_secant"] = float(np.polyfit(np.log(scs), np.mean(logf, axis=0), 1)[0])
        out["xi_secant_seeds"] = len(full)
        # its error: the standard error of the seeds' own secant slopes
        per_seed = [float(np.polyfit(np.log(scs), f, 1)[0]) for f in logf]
        out["xi_secant_by_seed"] = per_seed
        out["xi_secant_error"] = (float(np.std(per_seed, ddof=1) / math.sqrt(len(per_seed)))
                                  if len(per_seed) > 1 else None)


def viscosity_points(out: dict):
    """(area fraction, eta, T_G, run index) of every fluid bin where the profiles check measured
    eta (shear rate above 0.3x its run's largest), over all runs and amplitudes."""
    pts = []
    entries = [e for run in out["runs"] for e in run["checks"]["replicas"]]
    for k, entry in enumerate(entries):  # k: one (phi, F0) run
        v = entry.get("viscosity")
        if v:
            for p, e, t in zip(v["area_fraction"], v["eta"], v["temperature"], strict=True):
                pts.append((p, e, t, k))
    return np.asarray(pts, float).reshape(-1, 4)


def viscosity_collapse(out: dict) -> dict | None:
    pts = viscosity_points(out)
    sel = pts[:, 0] < out["rho_c"]
    if sel.sum() < 3:
        return None
    fit = box.power_law(out["rho_c"] - pts[sel, 0], pts[sel, 1])
    # the same with T_G as a second variable: eta ~ (rho_c - rho)^a T_G^b, least squares in logs
    a = np.column_stack([np.ones(sel.sum()), np.log(out["rho_c"] - pts[sel, 0]),
                         np.log(pts[sel, 2])])
    coef = np.linalg.lstsq(a, np.log(pts[sel, 1]), rcond=None)[0]
    resid = np.log(pts[sel, 1]) - a @ coef
    cov = np.linalg.inv(a.T @ a) * np.sum(resid**2) / max(sel.sum() - 3, 1)
    one = np.log(pts[sel, 1]) - np.log(fit.prefactor) - fit.exponent * a[:, 1]
    # neighbouring bins of one run are correlated, so the pooled fit's error (points taken as
    # independent) is too small: the spread of the runs' own exponents is the honest one
    each = []
    for k in sorted({int(v) for v in pts[sel, 3]}):
        mine = sel & (pts[:, 3] == k)
        if mine.sum() >= 3:
            each.append(box.power_law(out["rho_c"] - pts[mine, 0], pts[mine, 1]).exponent)
    spread = (float(np.std(each, ddof=1) / np.sqrt(len(each))) if len(each) > 1 else None)
    return {"fit_vs_rho_c_minus_rho": fit._asdict(), "points": int(sel.sum()),
            "exponent_by_run": each, "exponent_error_from_runs": spread,
            "runs": len({int(v) for v in pts[sel, 3]}),
            "with_temperature": {"exponent_rho": float(coef[1]),
                                 "exponent_rho_error": float(np.sqrt(cov[1, 1])),
                                 "exponent_temperature": float(coef[2]),
                                 "exponent_temperature_error": float(np.sqrt(cov[2, 2])),
                                 "log_scatter": float(np.std(resid))},
            "log_scatter_rho_only": float(np.std(one))}


def steadiness(visc: dict) -> float:
    """The largest relative change of Delta v_y between the last two windows of any run."""
    worst = 0.0
    for run in visc["runs"]:
        dv = np.asarray(run["by_window"]["delta_vy"])
        if dv.shape[-1] > 1:
            worst = max(worst, float(np.max(np.abs(dv[:, -1] - dv[:, -2]) / np.abs(dv[:, -1]))))
    return worst


def profile_checks(prof: dict) -> dict:
    """The stress checks of a profiles run (its JSON or the dict it writes), with d(rho U_y)/dt
    from its last two windows: the summary recomputes them from the stored profiles, so the
    rules below apply to a stored run too (in memory only)."""
    bw = prof.get("by_window") or {}
    rate = None
    if len(bw.get("time", [])) > 1:
        momentum, mid = np.asarray(bw["momentum_y"]), np.asarray(bw["time"])
        rate = (momentum[:, -1] - momentum[:, -2]) / (mid[-1] - mid[-2])
    return stress_checks(prof["profiles"], np.asarray(prof["x"]), prof["L"], prof["N"],
                          np.asarray(prof["amplitude"]), prof["fluid"], rate)


def stress_checks(prof, x, L, n, amps, fluid, momentum_rate=None) -> dict:
    """Eq. 4.6 in the solid, S_xy(x) = n L F0 / (2 pi) sin(2 pi x / L), and the momentum balance
    dS_xy/dx = n(x) F_y(x) - d(rho U_y)/dt in either state (the rate from the last two
    windows, ``momentum_rate``, (replicas, bins); the integrand's mean, the net force that
    moves the centre of mass, removed): the measured amplitude of the sine against the
    prediction (its error from the bins' errors, taken as independent), and the fluid's
    viscosity eta = |S_xy| / |shear rate| against area fraction."""
    st = np.asarray(prof["profile_stress"])  # (replicas, bins, part, a, b)
    sxy = st[..., 0, 1].sum(-1)  # kinetic + static, (replicas, bins)
    sxy_error = np.sqrt((np.asarray(prof["profile_stress_error"])[..., 0, 1] ** 2).sum(-1))
    sine = np.sin(2 * np.pi * x / L)
    out = {"replicas": []}
    rho = n / L**2
    count = np.asarray(prof["profile_count"])  # disks per bin (mean)
    width = x[1] - x[0]
    for k, f0 in enumerate(amps):
        amp_meas = float(np.sum(sxy[k] * sine) / np.sum(sine * sine))
        amp_error = float(np.sqrt(np.sum((sine * sxy_error[k]) ** 2)) / np.sum(sine * sine))
        predicted = rho * L * f0 / (2 * np.pi)
        local_n = count[k] / (width * L)

        def balance(integrand):
            # integrate over x to the bin centres (midpoint rule), the periodic part only
            integrand = integrand - integrand.mean()
            integral = (np.cumsum(integrand) - 0.5 * integrand) * width
            integral -= integral.mean()
            return float(np.sum(integral * sine) / np.sum(sine * sine))

        force = local_n * f0 * np.cos(2 * np.pi * x / L)
        amp_int = balance(force)
        entry = {"F0": float(f0), "fluid": bool(fluid[k]), "Sxy_sine_amplitude": amp_meas,
                 "Sxy_sine_amplitude_error": amp_error, "relative_error": amp_error / amp_meas,
                 "eq_4_6_amplitude": predicted, "ratio_to_eq_4_6": amp_meas / predicted,
                 "momentum_balance_amplitude": amp_int,
                 "ratio_to_momentum_balance": amp_meas / amp_int,
                 "Sxx_relative_spread": float(np.std(st[k, :, :, 0, 0].sum(-1))
                                              / abs(np.mean(st[k, :, :, 0, 0].sum(-1))))}
        if momentum_rate is not None:
            with_rate = balance(force - momentum_rate[k])
            entry["momentum_balance_with_rate_amplitude"] = with_rate
            entry["ratio_to_momentum_balance_with_rate"] = amp_meas / with_rate
        rate = np.asarray(prof["profile_shear_rate"])[k]
        phi = np.asarray(prof["profile_area_fraction"])[k][:, 0]
        big = np.abs(rate) > 0.3 * np.max(np.abs(rate))
        if fluid[k] and big.sum() >= 3:
            eta = np.abs(sxy[k][big] / rate[big])
            temperature = np.asarray(prof["profile_temperature"])[k]
            entry["viscosity"] = {"area_fraction": phi[big], "eta": eta,
                                  "temperature": temperature[big], "bins": int(big.sum())}
            sel = phi[big] < 0.84
            if sel.sum() >= 3:
                fit = box.power_law(0.84 - phi[big][sel], eta[sel])
                entry["viscosity"]["fit_vs_0.84_minus_phi"] = fit._asdict()
        out["replicas"].append(entry)
    return out


def locality_comparison(out: dict) -> list[dict]:
    """The largest L's class means over the smallest L's, per F0 L and quantity."""
    runs = sorted(out["runs"], key=lambda r: r["L"])
    small, large = runs[0], runs[-1]
    if small is large:
        return []
    rows = []
    for k, fl in enumerate(out["FL"]):
        if not (small["fluid"][k] and large["fluid"][k]):
            rows.append({"FL": fl, "both_fluid": False})
            continue
        row = {"FL": fl, "both_fluid": True, "L": [small["L"], large["L"]],
               "delta_vy_over_L": [abs(small["delta_vy"][k]) / small["L"],
                                   abs(large["delta_vy"][k]) / large["L"]]}
        for q in LOCALITY_QUANTITIES:
            a = np.asarray(small["classes"][q]["mean"][k], float)
            da = np.asarray(small["classes"][q]["error"][k], float)
            b = np.asarray(large["classes"][q]["mean"][k], float)
            db = np.asarray(large["classes"][q]["error"][k], float)
            ratio = b / a
            row[q] = {"ratio": ratio, "error": np.abs(ratio) * np.hypot(da / a, db / b)}
        rows.append(row)
    return rows


def fsl_fit(points: list[dict]) -> dict:
    """Table 4.3's quantity over every (L, seed) point of one dwell (``box.inverse_size_fit``)."""
    L = [c["L"] for c in points]
    fit = box.inverse_size_fit(L, [c["FsL"] / c["L"] for c in points],
                               [c["error"] / c["L"] for c in points])
    return {**fit._asdict(), "L": L, "dwell": points[0]["dwell"]}


def pm(v, e, digits=3) -> str:
    return f"{v:.{digits}g} +- {e:.2g}" if e is not None else f"{v:.{digits}g}"


def sigma_verdict(ours, error, thesis, thesis_error=0.0) -> str:
    """Relative deviation and whether it exceeds twice the combined error."""
    d = (ours - thesis) / thesis
    sigma = math.hypot(error or 0.0, thesis_error or 0.0)
    beyond = abs(ours - thesis) > 2 * sigma
    return f"{d:+.0%} ({'beyond' if beyond else 'within'} 2 sigma)"


def stretched_beyond(prof: dict) -> dict:
    """The stretched-bridge fraction counting only separations beyond a tolerance, from the
    bridge-separation histogram (bin edges on multiples of 5e-4) over all bridges
    (bridges per disk x N / 2): how much of Fig. 4.22's number depends on what "no longer
    overlapping" means when the bridges of a solid sit within 1e-3 of contact."""
    h = prof["distributions"]["bridge_separation"]
    edges = np.asarray(h["edges"])
    total = np.asarray(prof["bridges_per_disk"]) * prof["N"] / 2
    out = {}
    for tol in TOLERANCES:
        k = int(np.searchsorted(edges, tol - 1e-12))
        beyond = np.asarray(h["counts"])[:, k:].sum(-1)
        out[f"{tol:g}"] = beyond / total
    return out


def fluidization_protocols(loop: dict, flu: dict, thesis_ramps: list) -> list:
    """F_f as each protocol found it: the thesis's up leg (from each kind of stored solid), the
    loop's up leg, single jumps, step ramps."""
    rows = []
    for tr in thesis_ramps:
        if "values" not in tr:
            continue
        v = np.asarray(tr["values"], float)
        # the seeds the ramp ran: its brackets' count (a run may store fewer solids than asked)
        seeds = len(tr["brackets"]) if "brackets" in tr else tr["seeds"]
        held = [b is None for b in tr.get("brackets", [])]
        row = {"protocol": f"thesis's up leg from the solid at {tr['solid_at']:.3g}"
                           + (f" ({tr['solids']})" if tr.get("solids") else "")
                           + f" (steps {THESIS_UP['fine_step']:g} to "
                           f"{THESIS_UP['fine_until']:g}, then {THESIS_UP['coarse_step']:g}; "
                           f"dwell {tr['dwell']:g}), {seeds} seed(s)"
                           + ("" if "brackets" in tr else f", stopped after {v.size} plateaus")
                           + (f", {sum(held)} of them solid up to {v.max():.4g}"
                              if any(held) and tr.get("F_f") else ""),
               "F_f": tr.get("F_f")}
        if row["F_f"] is None:
            row["solid_up_to"] = float(v.max())
        rows.append(row)
    if loop.get("up"):
        ff = loop.get("F_f")
        rows.append({"protocol": f"loop up leg, steps {loop['up_step']:g}, dwell "
                                 f"{loop['dwell']:g}", "F_f": ff,
                     "solid_up_to": None if ff else float(np.max(loop["up"]["values"])),
                     "load_step": float(loop["up_step"]), "dwell": float(loop["dwell"])})
    if flu.get("jumps"):
        j = flu["jumps"]
        ff = flu.get("F_f_jump")
        rows.append({"protocol": f"jump from the solid at {flu['solid_at']:g}, dwell "
                                 f"{j['dwell']:g}", "F_f": ff,
                     "solid_up_to": None if ff else float(np.max(j["amplitudes"])),
                     "brackets": j["brackets"], "jump": True, "dwell": float(j["dwell"])})
    ramps = flu.get("ramps") or {}
    if "values" in ramps:
        v = np.asarray(ramps["values"], float)
        f = np.asarray(ramps["fluid"], bool)
        steps = list(ramps["step_sizes"]) * int(ramps.get("seeds", 1))
        for r, step in enumerate(steps):
            hit = np.nonzero(f[:, r])[0]
            row = {"protocol": f"ramp, steps {step:g}, dwell {ramps['dwell']:g}",
                   "load_step": float(step), "dwell": float(ramps["dwell"]),
                   "seed": r // len(ramps["step_sizes"])}
            if hit.size:
                low = v[hit[0] - 1, r] if hit[0] else flu["solid_at"]
                row["F_f"] = jsonable(box.Bracket(float(low), float(v[hit[0], r])))
            else:
                row["F_f"], row["solid_up_to"] = None, float(v[-1, r])
            rows.append(row)
    return rows


def mismatch_wandering(energy: dict, from_span: float = 100.0) -> dict | None:
    """The long runs' integrated (W_in - W_out) / W_in of the fluid replicas over T >=
    ``from_span``: how often it changes sign per replica (it equals the change of stored energy
    over W_in within the books residual, so a sign change is the stored energy crossing its
    starting value) and its median |value| over the first and the last tenth of those T. A
    bounded stored energy makes the ratio fall as 1 / T; one that wanders keeps it at the
    size of its excursions. None with fewer than 10 such spans."""
    span = np.asarray(energy["span"], float)
    rel = np.asarray(energy["relative_difference_by_span"], float).reshape(span.size, -1)
    late = span >= from_span
    if late.sum() < 10:
        return None
    fluid = np.nonzero(np.asarray(energy["fluid"], bool))[0]
    x = rel[late][:, fluid]
    tenth = max(1, x.shape[0] // 10)
    return {"from_span": from_span, "sign_changes": [int(np.sum(np.diff(np.sign(x[:, r])) != 0))
                                                     for r in range(x.shape[1])],
            "first_tenth_median": float(np.median(np.abs(x[:tenth]))),
            "last_tenth_median": float(np.median(np.abs(x[-tenth:])))}


def mismatch_resolution(ens: dict) -> dict | None:
    """The ensemble's late-window power mismatch of its fluid replicas against its own window
    error: how many lie within 2 sigma of a balance, the median error (what one replica can
    resolve), and their inverse-variance pooled mean with its error and chi2 per replica about
    it (the window errors add P_in's and P_out's in quadrature, as if independent: chi2 < 1
    says they are conservative)."""
    fl = np.asarray(ens.get("fluid", []), bool)
    if "power_mismatch_error" not in ens or not fl.any():
        return None
    value = np.asarray(ens["power_mismatch"], float)[fl]
    error = np.asarray(ens["power_mismatch_error"], float)[fl]
    # the pooled (inverse-variance) mean tests a common offset the single replicas cannot
    w = 1.0 / error ** 2
    mean = float(np.sum(w * value) / np.sum(w))
    return {"replicas": int(fl.sum()), "within_2_sigma": int(np.sum(np.abs(value) <= 2 * error)),
            "median_error": float(np.median(error)), "pooled_mean": mean,
            "pooled_error": float(1.0 / np.sqrt(np.sum(w))),
            "chi2_per_replica": float(np.mean(((value - mean) / error) ** 2)),
            "positive": int(np.sum(value > 0))}


def _edges(f: dict | None) -> dict | None:
    """A bracket's edges, or a seed mean's value +- error (:func:`combine`'s dicts)."""
    if f is None:
        return None
    if "low" in f:
        return f
    return {"low": f["value"] - f["error"], "high": f["value"] + f["error"]}


def load_step_ordering(protocols: list) -> dict:
    """Does a bigger load step melt the solid at a lower F0? Over every pair of protocols at
    one dwell with different load steps (a jump counts as the largest step; two single-seed
    ramps only within one seed): 'lower' where
    the bigger step's F_f lies below the smaller step's (its bracket's top below the other's
    bracket bottom or below the load the smaller step held to), 'higher' where it lies above,
    'open' where the brackets overlap or both held."""
    counts = {"lower": 0, "higher": 0, "open": 0}
    steps = [(math.inf if p.get("jump") else p["load_step"], p) for p in protocols
             if p.get("jump") or p.get("load_step") is not None]
    for step_a, a in steps:
        for step_b, b in steps:
            if not (a["dwell"] == b["dwell"] and step_a < step_b):
                continue
            if "seed" in a and "seed" in b and a["seed"] != b["seed"]:
                continue  # two single-seed ramps compare within one seed, not across seeds
            fa, fb = _edges(a.get("F_f")), _edges(b.get("F_f"))
            low_a = fa["low"] if fa else a.get("solid_up_to")  # a held at least to here
            low_b = fb["low"] if fb else b.get("solid_up_to")
            if fb and low_a is not None and fb["high"] <= low_a:
                counts["lower"] += 1
            elif fa and low_b is not None and low_b >= fa["high"]:
                counts["higher"] += 1
            else:
                counts["open"] += 1
    return counts


def part_wall_s(part: dict) -> float:
    """A part's wall time: its last run's, or the sum over its points or runs where a resumed
    run kept those of an earlier one."""
    kept = [sum(e.get("wall_s", 0.0) for k in keys for e in part.get(k, [])
                if isinstance(e, dict))
            for keys in (("points",), ("runs",), ("sizes", "dwell_checks"))]
    return max([part.get("wall_s", float("nan"))] + kept) if part else float("nan")


def single_seed_verdict(spread: dict | None) -> str:
    """The thesis's F_f is one loop of one configuration: against the seeds' spread (one more
    seed's predictive distribution), not against the error of our mean."""
    if not spread:
        return ""
    inside = spread["p_below"] >= 0.025  # two-sided 5 %
    return (" for our mean; as one seed's value (the thesis ran one loop) "
            + ("within" if inside else "outside") + " the seed scatter (probability "
            f"{spread['p_below']:.2g} of one at or below it; two-sided 5 % level)")


def phase_verdict(ph: dict) -> str:
    """F_s L against Table 4.3 where a row sits at phi = 0.70 (+- 0.01), the order of the lines,
    and F_f / F_s."""
    bits, L = [], ph["L"]
    for r in ph["rows"]:
        s0 = r["solidify"][0]
        if s0 and abs(r["phi"] - 0.70) < 0.01:
            bits.append(f"F_s L at phi {r['phi']:.3f} "
                        + sigma_verdict(s0["value"] * L, s0["error"] * L, THESIS["FsL_070"]))
    both = [r for r in ph["rows"] if r["solidify"][1] and r["fluidize"][0]]
    if both:
        above = all(r["solidify"][1]["value"] > r["fluidize"][0]["value"] for r in both)
        bits.append("the S_c = 0.05 solidification line lies "
                    + ("above" if above else "not everywhere above")
                    + " the S_c = 0.01 fluidization line")
    rising = []
    for key, k, name in (("solidify", 0, "F_s"), ("fluidize", 0, "F_f"),
                         ("solidify", 1, "F_s(S_c = 0.05)"), ("fluidize", 1, "F_f(S_c = 0.05)")):
        line = [r[key][k] for r in sorted(ph["rows"], key=lambda r: r["phi"])
                if len(r[key]) > k and r[key][k]]
        steps = [np.sign(b["value"] - a["value"]) if abs(b["value"] - a["value"]) >
                 2 * math.hypot(a["error"], b["error"]) else 0
                 for a, b in zip(line[:-1], line[1:], strict=True)]
        if steps:
            rising.append(f"{name} at {sum(x > 0 for x in steps)} of {len(steps)}"
                          + (f" (falls at {sum(x < 0 for x in steps)})"
                             if any(x < 0 for x in steps) else ""))
    if rising:
        bits.append("rises toward RCP beyond 2 sigma between neighbouring phi: "
                    + ", ".join(rising))
    ratios = [r["fluidize"][0]["value"] / r["solidify"][0]["value"] for r in ph["rows"]
              if r["fluidize"][0] and r["solidify"][0]]
    if ratios:
        bits.append(f"F_f / F_s = {min(ratios):.1f}-{max(ratios):.1f} (thesis 1.54 at 0.70; "
                    "row 4b)")
    return "; ".join(bits) or "-"


def statics_verdict(stat: dict | None, sweep: dict | None = None) -> str:
    """What the gradient route says, from its mechanisms (folds do not depend on S_c at all)
    and, against the sweep's xi (``sweep``: exponent, exponent_error), whether the frozen
    solid's static secant exponent lies below it beyond 2 sigma."""
    if not stat or not stat.get("xi_gradient"):
        return ""
    g = stat["xi_gradient"]
    mechanisms = g["mechanisms"]
    text = ("; gradients: every quasi-static threshold at S_c = "
            f"{g['at_rupture_separation']:g} is a fold (no S_c dependence)"
            if all(m == "fold" for m in mechanisms) else
            f"; gradients: mechanisms {', '.join(mechanisms)}")
    secant = stat.get("xi_secant")
    if sweep and secant is not None:
        error = math.hypot(sweep["exponent_error"], stat.get("xi_secant_error") or 0.0)
        below = secant < sweep["exponent"] - 2 * error
        text += (f"; the static secant xi {secant:.2f}"
                 + (f" +- {stat['xi_secant_error']:.2f}" if stat.get("xi_secant_error") else "")
                 + " lies "
                 + ("below the sweep's beyond 2 sigma, so the sweep's xi is not a static "
                    "strength of the frozen solid" if below else
                    "within 2 sigma of the sweep's or above it"))
    return text


def dry_checks_verdict(checks: dict | None) -> str:
    if not checks or checks.get("prefactor_seed_error") is None:
        return ""
    text = ("; prefactor " + sigma_verdict(checks["prefactor_seed_mean"],
                                           checks["prefactor_seed_error"], 9.24))
    need = checks.get("damping_for_thesis_prefactor")
    if need is not None:
        text += f": the thesis's 9.24 would need the damping x {need:.2g}"
    return text
