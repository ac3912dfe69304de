"""Part flows: the H-series (Figs. 3.1-3.10) in the chosen model, its summary (V(H), P(H), the
stress crossover, profiles) and its results rows."""

from __future__ import annotations

import math
import os
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from reporting import RESULTS  # noqa: E402

from wetjax.studies import channel as ch  # noqa: E402

from . import common
from .analysis import line_fit, profile_fits, sigmas, steady_from, weighted_line
from .common import (
    CHOSEN_MODEL,
    MODELS,
    files,
    log,
    model_verdict,
    run,
    shown_command,
    stored_runs,
    write,
)
from .g1 import fmt

# part flows: the H-series (Figs. 3.1-3.10) in one candidate model (--model LABEL), each
# height stored as it finishes
FLOWS_SETTINGS = {"quick": dict(heights=(18.0, 24.0, 30.0, 36.0), duration=4000.0, window=50.0),
                  "full": dict(heights=tuple(float(h) for h in range(18, 41, 2)),
                               duration=10000.0, window=50.0),
                  "tiny": dict(heights=(10.0, 12.0), duration=2.0, window=0.5, dt_factor=0.5)}


def part_flows(args, s, pile) -> None:
    """The thesis's H-series at g = 0.1 in the model ``--model`` names (one of MODELS): per
    height the steady-state books, profiles (drift, area fraction, T_G, bridges, stress) and
    the channel's pressure; V(H) and P(H) are fitted over the steady heights in the summary."""

    model = {m[0]: m for m in MODELS}.get(args.model or CHOSEN_MODEL)
    if model is None:
        raise SystemExit(f"unknown --model {args.model!r}")
    label, law, stiffness, wall, dt = model
    dt *= FLOWS_SETTINGS[args.setting].get("dt_factor", 1.0)  # the tiny pile's small disks
    t0 = time.time()
    particles, prepared = pile
    f = FLOWS_SETTINGS[args.setting]
    path = files("flows")[0]
    stored = stored_runs(path, setting=args.setting, model=label)
    runs = dict(stored)
    heights = ([float(h) for h in args.heights.split(",")] if args.heights else f["heights"])
    for height in heights:
        key = f"H{height:g}"
        if key in stored:
            log(f"flows: {label} {key} stored, kept")
            continue
        log(f"flows: {label} {key} (t = {f['duration']:g}, dt = {dt:g})")
        r = run(particles, prepared.width, height, wall, dict(s, window=f["window"]), dt=dt,
                 duration=f["duration"], gravity=0.1, repulsion=law, stiffness=stiffness,
                 extra=ch.PROFILES)
        r["label"], r["verdict"] = key, model_verdict(r)
        runs[key] = r
        log(f"flows: {key}: {r['verdict']}")
        # read-merge-write: heights another process stored meanwhile are kept
        now = stored_runs(path, setting=args.setting, model=label)
        if now:
            runs = now | {key: r}
        ordered = sorted(runs.values(), key=lambda x: x["H"])
        out = dict(setting=args.setting, model=label, law=law, stiffness=stiffness, wall=wall,
                   dt=dt, g=0.1, theta_deg=30.0, S_c=0.01, duration=f["duration"],
                   window=f["window"], command="python experiments/chapter3.py --parts flows "
                   f"--model {label}" + (" --full" if args.full else ""),
                   wall_s=time.time() - t0, runs=ordered)
        write("flows", out, ordered, f"chapter 3 channel, {label} at g = 0.1 ({args.setting})")


def _steady_row(fl: dict, h: dict, order: list) -> str:
    steady = "; ".join(
        f"H = {k[1:]}: {'steady' if h[k]['steady'] else 'not steady'} (dK/dt late "
        f"{fmt(h[k]['late_drift']['slope'])} +- {fmt(h[k]['late_drift']['slope_error'])}, "
        f"second half {fmt(h[k]['second_half_drift']['slope'])} +- "
        f"{fmt(h[k]['second_half_drift']['slope_error'])}; {h[k]['ruptures_per_disk']:.3g} "
        "ruptures per disk in all" + ("" if h[k]["steady_from"] is None else
                                      f", no drift from t = {h[k]['steady_from']['time']:.4g}, "
                                      f"{h[k]['steady_from']['ruptures_per_disk']:.3g} ruptures "
                                      "per disk") + ")" for k in order)
    return (f"| steady state (Fig. 3.1) | after ~5000 ruptures per disk | {steady} | "
            f"{len(fl['steady_heights'])} of {len(order)} heights steady |")


def _fit_rows(fl: dict, h: dict, order: list) -> list[str]:
    """V(H) and P(H) over the steady heights, or why not fitted (with the fit over every
    height as a guide)."""
    rows = []
    for name, thesis, text in (("V_fit", (0.58, 13.0), "V = (2K/m)^0.5 = 0.58 (H - 13) (eq. 3.3)"),
                               ("P_fit", (1.36, 12.0), "P = 1.36 (H - 12) (eq. 3.5)")):
        fit = fl.get(name)
        every = fl.get(f"{name}_all")
        guide = "" if every is None else (
            f"; over all {every['points']} heights, steady or not: {fmt(every['slope'])} +- "
            f"{fmt(every['slope_error'])} (H - {fmt(every['offset_H'])} +- "
            f"{fmt(every['offset_H_error'])}), chi2/dof {every['chi2_per_dof']:.2g}; per "
            "height: " + ", ".join(
                f"H = {k[1:]}: " + (fmt(h[k]["V_from_K"]) if name == "V_fit" else
                                    f"{fmt(h[k]['pressure']['mean'])} +- "
                                    f"{fmt(h[k]['pressure']['error'])}") for k in order))
        if fit is None:
            rows.append(f"| {text} | {thesis[0]} (H - {thesis[1]:g}) | not fitted: "
                        f"{fl.get('fit_reason', '')}{guide} | - |")
            continue
        # weighted_line's errors are already scaled by sqrt(chi2/dof) where it exceeds 1
        scaled = " (errors scaled by sqrt(chi2/dof))" if fit["chi2_per_dof"] > 1 else ""
        rows.append(
            f"| {text} | {thesis[0]} (H - {thesis[1]:g}) | {fmt(fit['slope'])} +- "
            f"{fmt(fit['slope_error'])} (H - {fmt(fit['offset_H'])} +- "
            f"{fmt(fit['offset_H_error'])}), {fit['points']} steady heights, chi2/dof "
            f"{fit['chi2_per_dof']:.2g}{scaled}{guide} | slope "
            f"{sigmas(fit['slope'], fit['slope_error'], thesis[0])}, offset "
            f"{sigmas(fit['offset_H'], fit['offset_H_error'], thesis[1])} |")
    return rows


def _stress_rows(fl: dict, h: dict, order: list) -> list[str]:
    """The kinetic-static crossover and the pressure's isotropy."""
    c = fl["stress_crossover"]
    crossover = ("| kinetic stress overtakes static (Fig. 3.3) | H ~ 30 | "
                 + (f"H = {fmt(c['H'])} +- {fmt(c['error'])} (interpolated between H = "
                    f"{c['between'][0]:g} and {c['between'][1]:g})" if c["H"] is not None
                    else c["reason"]) + " | "
                 + ("-" if c["H"] is None else f"{c['H'] - 30:+.2g} (the thesis reads ~30 off "
                    "Fig. 3.3)") + " |")
    iso = "; ".join(f"H = {k[1:]}: S_xx {fmt(h[k]['S_xx']['mean'])} +- "
                    f"{fmt(h[k]['S_xx']['error'])}, S_yy {fmt(h[k]['S_yy']['mean'])} +- "
                    f"{fmt(h[k]['S_yy']['error'])}" for k in order)
    gaps = [(h[k]["S_yy"]["mean"] - h[k]["S_xx"]["mean"])
            / math.hypot(h[k]["S_xx"]["error"], h[k]["S_yy"]["error"]) for k in order]
    ratio = max(abs(h[k]["S_yy"]["mean"] / h[k]["S_xx"]["mean"] - 1) for k in order)
    return [crossover,
            f"| isotropic pressure (Figs. 3.9-3.10) | S_xx = S_yy | {iso} | S_yy - S_xx: "
            + ", ".join(f"{g:+.1f}" for g in gaps) + f" sigma; at most {ratio:.1%} |"]


def _drift_profile_row(h: dict, order: list) -> str:
    prof = "; ".join(
        f"H = {k[1:]}: quadratic chi2/dof {h[k]['profiles']['quadratic']['chi2_per_dof']:.2g}, "
        f"Bagnold {h[k]['profiles']['bagnold']['chi2_per_dof']:.2g}, mean drift "
        f"{fmt(h[k]['profiles']['mean_drift'])}" for k in order)
    closer = ""
    if "H36" in h:  # the thesis's two drifts at H = 36, 30 deg: Fig. 3.2's ~1.9, Fig. 3.14's 9
        d = h["H36"]["profiles"]["mean_drift"]
        closer = (f"; the mean drift at H = 36 ({d:.3g}) is "
                  + ("Fig. 3.2's (~1.9), not Fig. 3.14's V_x = 9" if abs(d - 1.9) < abs(d - 9.0)
                     else "Fig. 3.14's V_x = 9, not Fig. 3.2's ~1.9"))
    better = sum(h[k]["profiles"]["quadratic"]["chi2_per_dof"]
                 < h[k]["profiles"]["bagnold"]["chi2_per_dof"] for k in order)
    return ("| drift profile quadratic, not Bagnold y^1.5 (Fig. 3.2) | 0.2 + 0.155 y - "
            f"0.00255 y^2 (mean ~1.9 over 36) | {prof} | the quadratic fits better at "
            f"{better} of {len(order)} heights{closer} |")


def _bulk_row(h: dict, order: list) -> str:
    bulk = "; ".join(f"H = {k[1:]}: {fmt(h[k]['profiles']['bulk_area_fraction'])} (spread "
                     f"{h[k]['profiles']['bulk_area_fraction_spread']:.0%}), T_G "
                     f"{fmt(h[k]['profiles']['bulk_T_G'])} (spread "
                     f"{h[k]['profiles']['bulk_T_G_spread']:.0%})" for k in order)
    dev = "; ".join(f"H = {k[1:]}: area fraction "
                    f"{h[k]['profiles']['bulk_area_fraction'] - ref:+.3f}"
                    for k, ref in (("H18", 0.5), ("H36", 0.25)) if k in h)
    if "H36" in h:
        dev += f"; T_G at H = 36 x{h['H36']['profiles']['bulk_T_G'] / 60.0:.2g}"
    return ("| bulk area fraction ~0.5 (H = 18), ~0.25 (H = 36), flat; T_G flat, ~60 at "
            f"H = 36 (Figs. 3.5-3.6) | 0.5, 0.25; T_G ~60 | {bulk} | {dev or '-'} |")


def flows_table(fl: dict, fp: dict) -> str:
    """The results page's chapter-3 claim rows in the chosen model (part flows), from the JSON."""
    cmd = (f"`{shown_command(fp)}` ({fp['setting']}, t = {fp['duration']:g} per height, "
           f"{sum(r['wall_s'] for r in fl['per_height'].values()) / 60:.0f} min in all)")
    h = fl["per_height"]
    order = sorted(h, key=lambda k: float(k[1:]))
    rows = [f"Model {fl['model']} (law {fp['law']}, A = {fp['stiffness']:g}, {fp['wall']} top "
            f"wall, dt = {fp['dt']:g}) at g = {fp['g']:g}, theta = 30 deg, S_c = 0.01, every "
            f"row from {cmd}; late = the last fifth of the windows; errors: the scatter of "
            "window means over sqrt(windows).", "",
            "| claim | thesis | ours | deviation |", "|---|---|---|---|",
            _steady_row(fl, h, order), *_fit_rows(fl, h, order), *_stress_rows(fl, h, order),
            _drift_profile_row(h, order), _bulk_row(h, order)]
    return "\n".join(rows)


def plot_profiles(fp: dict) -> None:
    """figures/channel_flows_profiles.png (Figs. 3.2, 3.5, 3.6, 3.8, 3.9): the late profiles of
    every height of part flows along y -- drift, area fraction, T_G, bridges, S_xx, S_yy, S_xy
    -- a view redrawn from the JSON."""
    panels = (("profile_velocity", lambda m: m[:, 0], "drift v_x [d / t0]"),
              ("profile_area_fraction", lambda m: m[:, 0] if m.ndim > 1 else m, "area fraction"),
              ("profile_temperature", lambda m: m, "T_G [f_LB d]"),
              ("profile_bridges", lambda m: m, "bridges per disk"),
              ("profile_stress", lambda m: m[:, 0, 0, 0] + m[:, 1, 0, 0], "S_xx [f_LB / d]"),
              ("profile_stress", lambda m: m[:, 0, 1, 1] + m[:, 1, 1, 1], "S_yy [f_LB / d]"),
              ("profile_stress", lambda m: m[:, 0, 0, 1] + m[:, 1, 0, 1], "S_xy [f_LB / d]"))
    fig, axes = plt.subplots(1, len(panels), figsize=(2.6 * len(panels), 3.6), sharey=True)
    for r in sorted(fp["runs"], key=lambda r: r["H"]):
        for ax, (name, pick, label) in zip(axes, panels, strict=True):
            m = np.asarray(r["late_profiles"][name]["mean"], float)
            y = np.arange(m.shape[0]) + 0.5
            ax.plot(pick(m), y, label=f"H = {r['H']:g}")
            ax.set_xlabel(label, fontsize=8)
    axes[0].set_ylabel("y [d]")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"chapter 3 profiles, {fp['model']} at g = 0.1, last fifth of t = "
                 f"{fp['duration']:g} ({fp['setting']})", fontsize=9)
    fig.tight_layout()
    path = os.path.join(common.FIGURES, "channel_flows_profiles.png")
    RESULTS.regenerate(path)
    RESULTS.save_figure(fig, path, dpi=110)
    plt.close(fig)


def flows_summary(fp: dict) -> dict:
    """V(H) (eq. 3.3) and P(H) (eq. 3.5) over the steady heights of part flows, and the
    height where the kinetic pressure overtakes the static one (Fig. 3.3), linearly
    interpolated between the two heights around the sign change of P_kin - P_static."""
    runs = sorted(fp["runs"], key=lambda r: r["H"])
    for r in runs:
        r["verdict"] = model_verdict(r)
    steady = [r for r in runs if r["verdict"]["steady"]]
    out = dict(model=fp["model"], setting=fp["setting"], heights=[r["H"] for r in runs],
               steady_heights=[r["H"] for r in steady],
               per_height={r["label"]: r["verdict"] | dict(
                   pressure=r["pressure"]["late"], kinetic_pressure=r["kinetic_pressure"]["late"],
                   static_pressure=r["static_pressure"]["late"],
                   S_xx=r["pressure"]["xx"], S_yy=r["pressure"]["yy"],
                   ruptures_per_disk=r["ruptures_per_disk"], profiles=profile_fits(r),
                   steady_from=steady_from(r),
                   kinetic_energy_slope=r["kinetic_energy_slope"],
                   kinetic_energy_slope_error=r["kinetic_energy_slope_error"],
                   wall_s=r["wall_s"]) for r in runs})
    def fits(chosen):
        return (line_fit(chosen),
                weighted_line([r["H"] for r in chosen],
                               [r["pressure"]["late"]["mean"] for r in chosen],
                               [r["pressure"]["late"]["error"] for r in chosen]))

    # three points at least: a line through two has no residual to test it by
    if len(steady) >= 3:
        out["V_fit"], out["P_fit"] = fits(steady)
    else:
        out.update(V_fit=None, P_fit=None,
                   fit_reason=f"{len(steady)} of {len(runs)} heights steady (three needed for "
                              "a line with a residual test)")
    # the same over every height, steady or not: a guide, not the claim's number
    out["V_fit_all"], out["P_fit_all"] = fits(runs) if len(runs) >= 2 else (None, None)
    diff = [(r["H"], r["kinetic_pressure"]["late"]["mean"] - r["static_pressure"]["late"]["mean"],
             np.hypot(r["kinetic_pressure"]["late"]["error"],
                      r["static_pressure"]["late"]["error"])) for r in runs]
    crossing = None
    for (h0, d0, e0), (h1, d1, e1) in zip(diff, diff[1:], strict=False):
        if d0 < 0 <= d1:
            h = h0 + (h1 - h0) * (-d0) / (d1 - d0)
            # error: the zero of the line through two uncertain points
            dh_dd0 = (h1 - h0) * d1 / (d1 - d0) ** 2
            dh_dd1 = -(h1 - h0) * d0 / (d1 - d0) ** 2
            crossing = dict(H=float(h), error=float(np.hypot(dh_dd0 * e0, dh_dd1 * e1)),
                            between=[h0, h1])
            break
    out["stress_crossover"] = crossing if crossing else dict(
        H=None, reason="kinetic minus static pressure does not change sign over the heights: "
        + ", ".join(f"H = {h:g}: {d:.3g} +- {e:.2g}" for h, d, e in diff))
    return out
