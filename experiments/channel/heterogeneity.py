"""Parts longer_bridges (Figs. 3.11-3.12: Delta rho against S_c) and leidenfrost (Figs.
3.18-3.20: the channel at g = 0.005); their summaries and results rows."""

from __future__ import annotations

import time
import warnings

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from reporting import RESULTS  # noqa: E402

import wetjax as wj  # noqa: E402
from wetjax.studies import channel as ch  # noqa: E402

from .analysis import sigmas, weighted_line
from .common import (
    CHOSEN_MODEL,
    files,
    jsonable,
    log,
    model_setup,
    model_verdict,
    run,
    shown_command,
    stored_runs,
    stratification,
)

# part longer_bridges (Figs. 3.11-3.12): the chosen model's H = 36 flow at g = 0.1 for longer
# rupture separations; each S_c stored as it finishes
LONGER_SETTINGS = {"quick": dict(separations=(0.01, 0.05, 0.09, 0.12, 0.15), prepare=1000.0,
                                 duration=1500.0, window=50.0, height=36.0),
                   "full": dict(separations=tuple(round(0.01 * k, 2) for k in range(1, 16)),
                                prepare=5000.0, duration=10000.0, window=50.0, height=36.0),
                   "tiny": dict(separations=(0.01, 0.1), prepare=1.0, duration=2.0, window=0.5,
                                height=12.0, dt_factor=0.5)}


def longer_protocol(args) -> dict:
    """What part longer_bridges' stored runs must share to be kept and extended."""
    return dict(setting=args.setting, model=args.model or CHOSEN_MODEL,
                prepare=LONGER_SETTINGS[args.setting]["prepare"])


def part_longer_bridges(args, s, pile) -> None:
    """Figs. 3.11-3.12: the H = 36 channel of the chosen model at g = 0.1, theta = 30 deg, first
    fluidized at S_c = 0.01 for ``prepare`` (a pile at rest with S_c >= 0.05 does not yield at
    30 deg: figures/channel_longer_bridges_from_rest.json), then run ``duration`` from that
    flowing state at each rupture separation S_c ("increasing the rupture separation"): the
    late area-fraction (and T_G, drift) profiles and eq. 3.6's Delta rho with its jackknife
    error; the summary fits Delta rho = a (S_c - S_0) over the separations beyond the gas
    state."""
    b = LONGER_SETTINGS[args.setting]
    label, law, stiffness, wall, scene, params = model_setup(args, b, pile)
    dt = params.dt
    t0 = time.time()
    particles, prepared = pile
    path = files("longer_bridges")[0]
    protocol = longer_protocol(args)
    runs = stored_runs(path, **protocol)
    state = None
    for sc in b["separations"]:
        key = f"S_c{sc:g}"
        if key in runs:
            log(f"longer_bridges: {key} stored, kept")
            continue
        if state is None:  # the flowing start, with a neighbour cutoff for the longest S_c
            state = wj.initial_state(scene, particles, params,
                                     max_rupture_separation=max(b["separations"]))
            state = wj.run(scene, state, params, int(round(b["prepare"] / dt))).state
            log(f"longer_bridges: fluidized at S_c = 0.01 to t = {float(state.time):g}")
        log(f"longer_bridges: {label} {key} (t = {b['duration']:g}, dt = {dt:g})")
        r = run(particles, prepared.width, b["height"], wall, dict(s, window=b["window"]),
                 dt=dt, duration=b["duration"], gravity=0.1, repulsion=law,
                 stiffness=stiffness, extra=ch.PROFILES[:4], rupture_separation=sc,
                 start=state)
        r["label"], r["verdict"] = key, model_verdict(r)
        log(f"longer_bridges: {key}: Delta rho {r['late_delta_rho']['mean']:.3g} +- "
             f"{r['late_delta_rho']['error']:.2g}, {r['verdict']}")
        runs = stored_runs(path, **protocol) | {key: r}
        ordered = sorted(runs.values(), key=lambda x: x["S_c"])
        out = dict(protocol, law=law, stiffness=stiffness, wall=wall, dt=dt, g=0.1,
                   theta_deg=30.0, H=b["height"], duration=b["duration"], window=b["window"],
                   command="python experiments/chapter3.py --parts longer_bridges"
                   + (" --full" if args.full else ""), wall_s=time.time() - t0, runs=ordered)
        RESULTS.write_json(path, out, default=jsonable)
        _plot_longer_bridges(out)
        log("wrote", path)


def _plot_longer_bridges(out: dict) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    for r in out["runs"]:
        phi = np.asarray(r["late_profiles"]["profile_area_fraction"]["mean"], float)
        phi = phi[:, 0] if phi.ndim > 1 else phi
        y = np.arange(len(phi)) + 0.5
        axes[0].plot(phi, y, label=f"S_c = {r['S_c']:g}")
        axes[1].plot(r["time"], r["delta_rho"], lw=0.8, label=f"S_c = {r['S_c']:g}")
    sc = [r["S_c"] for r in out["runs"]]
    axes[2].errorbar(sc, [r["late_delta_rho"]["mean"] for r in out["runs"]],
                     [r["late_delta_rho"]["error"] for r in out["runs"]], marker="o", ls="")
    x = np.linspace(0.085, max(sc + [0.15]), 20)
    axes[2].plot(x, 0.87 * (x - 0.085), "k--", lw=0.8, label="thesis 0.87 (S_c - 0.085)")
    axes[0].set(xlabel="area fraction (last fifth)", ylabel="y [d]")
    axes[1].set(xlabel="t [t0]", ylabel="Delta rho per window")
    axes[2].set(xlabel="rupture separation S_c [d]", ylabel="Delta rho (eq. 3.6)")
    axes[0].legend(fontsize=7)
    axes[2].legend(fontsize=7)
    fig.suptitle(f"Figs. 3.11-3.12: {out['model']}, H = {out['H']:g}, g = 0.1, t = "
                 f"{out['duration']:g} ({out['setting']})", fontsize=9)
    fig.tight_layout()
    RESULTS.save_figure(fig, files("longer_bridges")[1], dpi=110)
    plt.close(fig)


# part leidenfrost (Figs. 3.18-3.20): the chosen model's H = 36 flow prepared at g = 0.1, then
# run at g = 0.005; snapshots kept every snapshot_every for the plug's pictures
LEIDENFROST_SETTINGS = {"quick": dict(prepare=1000.0, duration=6000.0, window=10.0,
                                      gravity=0.005, snapshot_every=20.0, height=36.0),
                        "full": dict(prepare=5000.0, duration=20000.0, window=10.0,
                                     gravity=0.005, snapshot_every=50.0, height=36.0),
                        "tiny": dict(prepare=1.0, duration=2.0, window=0.2, gravity=0.005,
                                     snapshot_every=0.5, height=12.0, dt_factor=0.5)}


def part_leidenfrost(args, s, pile) -> None:
    """Figs. 3.18-3.20: the H = 36 channel of the chosen model at theta = 30 deg flows from rest
    at g = 0.1 for ``prepare`` (fluidized), then runs ``duration`` at g = 0.005 (a quench: the
    thesis reached it at the end of its gravity loop). Per window: K, V_x, T_G, Delta rho and
    the stratification (top third minus bottom third of the bulk area fraction); the plug's
    switching between its quartiles (dwell times and their coefficient of variation: about 1
    for random switching, near 0 for an oscillation); profiles with and without the plug;
    snapshots (Fig. 3.19's colours: bridged, unbridged, immobile) at the most and least
    stratified windows."""
    b = LEIDENFROST_SETTINGS[args.setting]
    label, _, _, _, scene, params = model_setup(args, b, pile)
    dt = params.dt
    t0 = time.time()
    particles, _ = pile
    f, kept = _quenched_flow(scene, particles, params, b)
    t = np.asarray(f.time)  # absolute: the run continues the prepared state's clock
    phi = np.asarray(f.mean["profile_area_fraction"], float)
    phi = phi[..., 0] if phi.ndim == 3 else phi
    strat = stratification(phi, b["height"])
    drho = ch.heterogeneity(phi, b["height"])
    k = f.mean["kinetic_energy"]
    tg = np.asarray(f.mean["profile_temperature"], float)
    prof = _ordering_profiles(phi, tg, strat)
    out = dict(setting=args.setting, model=label, dt=dt, H=b["height"], g=b["gravity"],
               g_prepare=0.1, prepare=b["prepare"], theta_deg=30.0, S_c=0.01,
               duration=b["duration"], window=b["window"],
               command="python experiments/chapter3.py --parts leidenfrost"
               + (" --full" if args.full else ""), wall_s=time.time() - t0,
               time=t, kinetic_energy_per_disk=k, downhill_velocity=f.mean["downhill_velocity"],
               granular_temperature=f.mean["granular_temperature"],
               rupture_rate=f.mean["rupture_rate"], delta_rho=drho, stratification=strat,
               area_fraction_profiles=np.round(phi, 5), temperature_profiles=np.round(tg, 5),
               profiles=prof, outside=f.outside, disks_outside=f.mean["disks_outside"])
    RESULTS.write_json(files("leidenfrost")[0], out, default=jsonable)
    _plot_leidenfrost(scene, kept, out, prof, b,
                      f"{label}, H = {b['height']:g}, g = {b['gravity']:g} after "
                      f"t = {b['prepare']:g} at g = 0.1 ({args.setting})")
    log("wrote", files("leidenfrost")[0])


def _quenched_flow(scene, particles, params, b: dict):
    """The flow from rest at g = 0.1 for ``prepare``, then ``duration`` at the part's gravity,
    keeping a state every ``snapshot_every``: (the flow's windows, [(time, state)])."""
    state = wj.initial_state(scene, particles, params)
    state = wj.run(scene, state, params, int(round(b["prepare"] / params.dt))).state
    log(f"leidenfrost: prepared at g = 0.1 to t = {float(state.time):g}")
    kept = []

    def keep(st, _records):
        if not kept or float(st.time) >= kept[-1][0] + b["snapshot_every"] - 1e-9:
            kept.append((float(st.time), st))
        return False

    f = ch.flow(scene, particles, params.replace(gravity=b["gravity"]), b["duration"],
                window_time=b["window"], extra=ch.PROFILES[:4], start=state, on_chunk=keep)
    return f, kept


def _ordering_profiles(phi, tg, strat) -> dict:
    """The area-fraction and T_G profiles averaged over the windows of each ordering (the
    summary judges steadiness and switching)."""
    groups = {"dense_on_top": strat > 0.1, "dense_at_floor": strat < -0.1,
              "no_ordering": np.abs(strat) <= 0.1}
    with warnings.catch_warnings():  # bins no disk reached stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return {name: dict(windows=int(sel.sum()),
                           area_fraction=np.nanmean(phi[sel], 0).tolist() if sel.any() else None,
                           T_G=np.nanmean(tg[sel], 0).tolist() if sel.any() else None)
                for name, sel in groups.items()}


def _plot_leidenfrost(scene, kept, out: dict, prof: dict, b: dict, title: str) -> None:
    """Fig. 3.19: the most and least stratified windows' nearest kept states, the ordering's
    profiles, and the K(t) of Fig. 3.20 with the states' times marked."""
    from wetjax.io import render

    t, k, strat = out["time"], out["kinetic_energy_per_disk"], out["stratification"]
    times = np.array([x[0] for x in kept])
    # the most stratified window each way, and the least ordered one after the first fifth
    later = t >= t[0] + 0.2 * (t[-1] - t[0])
    picks = [int(np.argmax(strat)), int(np.argmin(strat)),
             int(np.argmin(np.where(later, np.abs(strat), np.inf)))]
    fig = plt.figure(figsize=(15, 7))
    grid = fig.add_gridspec(2, 4, height_ratios=(1.4, 1))
    marks = []
    for col, w in enumerate(picks):
        j = int(np.argmin(np.abs(times - t[w])))
        marks.append(times[j])
        ax = fig.add_subplot(grid[0, col])
        render.draw(ax, scene, kept[j][1],
                    title=f"t = {times[j]:.0f}, stratification {strat[w]:+.2f}")
    y = np.arange(out["area_fraction_profiles"].shape[1]) + 0.5  # the profiles' bins
    for row, (key, xlabel) in enumerate((("area_fraction", "area fraction"),
                                         ("T_G", "T_G [f_LB d]"))):
        ax = fig.add_subplot(grid[row, 3])
        for name, pr in prof.items():
            if pr[key] is not None:
                ax.plot(pr[key], y, label=f"{name} ({pr['windows']} windows)")
        ax.set(xlabel=xlabel, ylabel="y [d]")
        ax.legend(fontsize=7)
    ax = fig.add_subplot(grid[1, :3])
    ax.plot(t, k, lw=0.8)
    for m in marks:
        ax.axvline(m, color="r", lw=0.8)
    ax.set(xlabel="t [t0]", ylabel="K per disk [f_LB d]")
    ax.set_yscale("log")
    ax2 = ax.twinx()
    ax2.plot(t, strat, color="0.5", lw=0.6)
    ax2.set_ylabel("stratification: top third - bottom third (grey)")
    fig.suptitle(f"Figs. 3.18-3.20: {title}", fontsize=9)
    fig.tight_layout()
    RESULTS.save_figure(fig, files("leidenfrost")[1], dpi=100)
    plt.close(fig)


def longer_summary(lb: dict) -> dict:
    """Figs. 3.11-3.12 from part longer_bridges: Delta rho per S_c; the gas level is the
    smallest S_c's; the separations whose Delta rho exceeds it by three combined errors are
    the heterogeneous (bistable) ones, and Delta rho = slope (S_c - S_0) is fitted over them
    (weighted; at least two points)."""
    runs = sorted(lb["runs"], key=lambda r: r["S_c"])
    sc = np.array([r["S_c"] for r in runs])
    d = np.array([r["late_delta_rho"]["mean"] for r in runs])
    e = np.array([max(r["late_delta_rho"]["error"], 1e-6) for r in runs])
    above = (d - d[0]) > 3 * np.hypot(e, e[0])
    above[0] = False
    fit = weighted_line(sc[above], d[above], e[above]) if above.sum() >= 2 else None
    return dict(S_c=sc.tolist(), delta_rho=d.tolist(), delta_rho_error=e.tolist(),
                gas_level=[float(d[0]), float(e[0])], heterogeneous=above.tolist(),
                steady=[bool(r["verdict"]["steady"]) for r in runs],
                outside=[int(r["outside"]) for r in runs], fit=fit)


def leidenfrost_summary(lf: dict) -> dict:
    """Figs. 3.18-3.20 from part leidenfrost, recomputed from the stored series: whether the
    quenched channel reached a steady state (K's drift over the last fifth of the windows,
    AR(1)-widened), when K first fell below 1 % of its value at the quench (free cooling), the
    late stratification (dense on top: the Leidenfrost ordering; dense at the floor: condensed)
    and, only where K is steady, the plug's switching between the stratification's quartiles."""
    t = np.asarray(lf["time"], float)
    k = np.asarray(lf["kinetic_energy_per_disk"], float)
    strat = np.asarray(lf["stratification"], float)
    v = np.asarray(lf["downhill_velocity"], float)
    last = max(3, len(t) // 5)
    drift = wj.steady_states.drift_test(t[-last:], k[-last:], np.zeros(last), correlated=True)
    cold = np.flatnonzero(k < 0.01 * k[0])
    late = float(np.mean(strat[-last:]))
    ordering = ("dense on top of a dilute layer (Leidenfrost)" if late > 0.1 else
                "dense at the floor (condensed)" if late < -0.1 else "no ordering")
    sw = None
    if drift.steady:
        lo, hi = np.percentile(strat[-last:], [25, 75])
        if hi > lo:
            sw = ch.switching(t[-last:], strat[-last:], low=float(lo), high=float(hi))
    return dict(steady=bool(drift.steady), kinetic_energy_slope=float(drift.slope),
                kinetic_energy_slope_error=float(drift.slope_error),
                kinetic_energy_at_quench=float(k[0]), kinetic_energy_late=float(
                    np.mean(k[-last:])), cooled_below_1_percent_at=(
                    None if not cold.size else float(t[cold[0]])),
                late_stratification=late, late_ordering=ordering,
                late_V_x=float(np.mean(v[-last:])), late_windows=last,
                late_delta_rho=float(np.mean(np.asarray(lf["delta_rho"], float)[-last:])),
                switches=None if sw is None else len(sw.switches),
                dwell_cv=None if sw is None else sw.dwell_cv,
                outside=lf["outside"], g=lf["g"], duration=lf["duration"],
                setting=lf["setting"])


SWITCHES_FOR_STATISTICS = 10  # fewer switches (dwells + 1) do not tell random from periodic


def switching_verdict(switches: int | None, dwell_cv: float | None) -> str:
    """The thesis's 'coming and going irregularly': the plug's dwell times between switches of
    the ordering have a coefficient of variation ~1 if random (exponential dwells), ~0 if
    periodic. Ten switches (nine dwells) give the CV to roughly +-0.3, so fewer leave it
    open."""
    if switches is None:
        return "switching not measured (it is counted over steady late windows only)"
    if not switches:
        return "the plug never switched in this run: irregular switching not observed"
    if switches < SWITCHES_FOR_STATISTICS or dwell_cv is None:
        return (f"{switches} switches: too few to tell irregular from periodic "
                f"(needs >= {SWITCHES_FOR_STATISTICS})")
    return (f"switching irregular (dwell CV {dwell_cv:.2g})" if dwell_cv > 0.5 else
            f"switching close to periodic (dwell CV {dwell_cv:.2g}), against the claim")


def bridges_rows(out: dict, parts: dict) -> list[str]:
    """README rows of the longer bridges (Figs. 3.11-3.12) and the Leidenfrost state."""
    rows = []
    if "longer_bridges" in out:
        lb, p = out["longer_bridges"], parts["longer_bridges"]
        c = (f"`{shown_command(p)}` ({p['setting']}, t = {p['duration']:g} per S_c, "
             f"{p['wall_s'] / 60:.0f} min)")
        pts = ", ".join(f"{x:g}: {v:.3f} +- {err:.3f}" for x, v, err in
                        zip(lb["S_c"], lb["delta_rho"], lb["delta_rho_error"], strict=True))
        fit = lb["fit"]
        text = ("fewer than two separations beyond the gas level" if fit is None else
                f"{fit['slope']:.3g} +- {fit['slope_error']:.2g} (S_c - {fit['offset_H']:.3g} "
                f"+- {fit['offset_H_error']:.2g}), {fit['points']} points")
        dev = ("-" if fit is None else
               f"slope {sigmas(fit['slope'], fit['slope_error'], 0.87)}, onset "
               f"{sigmas(fit['offset_H'], fit['offset_H_error'], 0.085)}")
        rows.append(f"| Delta rho (eq. 3.6) against S_c at H = 36, g = 0.1 (Figs. 3.11-3.12) | "
                    f"gas below ~0.085, then 0.87 (S_c - 0.085) | per S_c: {pts}; fit {text} | "
                    f"{dev} | {c} |")
    if "leidenfrost" in out:
        lf, p = out["leidenfrost"], parts["leidenfrost"]
        c = (f"`{shown_command(p)}` ({p['setting']}, t = {p['duration']:g} at g = {p['g']:g} after "
             f"{p['prepare']:g} at g = 0.1, {p['wall_s'] / 60:.0f} min)")
        cooled = ("" if lf["cooled_below_1_percent_at"] is None else
                  f", below 1 % of it from t = {lf['cooled_below_1_percent_at']:.0f}")
        state = (f"late (last {lf['late_windows']} windows): {lf['late_ordering']}, "
                 f"stratification {lf['late_stratification']:+.2f}, Delta rho "
                 f"{lf['late_delta_rho']:.2f}, V_x {lf['late_V_x']:.3g}; K per disk "
                 f"{lf['kinetic_energy_at_quench']:.3g} at the quench, "
                 f"{lf['kinetic_energy_late']:.3g} late{cooled}; K "
                 + ("steady" if lf["steady"] else
                    f"not steady (dK/dt {lf['kinetic_energy_slope']:.2g} +- "
                    f"{lf['kinetic_energy_slope_error']:.2g})")
                 + ("" if lf["switches"] is None else
                    f"; {lf['switches']} switches, dwell-time CV {lf['dwell_cv']:.2g} "
                    "(random ~1, periodic ~0)") + f"; {lf['outside']} disks outside")
        ordered = lf["late_ordering"].endswith("(Leidenfrost)")
        verdict = ("a Leidenfrost state" if ordered and lf["steady"] else
                   "the Leidenfrost ordering, K not yet steady" if ordered else
                   "no Leidenfrost state in this run") + "; " + switching_verdict(
                       lf["switches"], lf["dwell_cv"])
        rows.append(f"| Leidenfrost state at g = {lf['g']:g} (Figs. 3.18-3.20): a dense plug over "
                    "a hot gas, coming and going irregularly | plug on top, switching not "
                    f"periodic | {state} | {verdict} | {c} |")
    return rows
