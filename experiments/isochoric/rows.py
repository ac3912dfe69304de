"""The chapter-4 results-page table (docs/results/chapter4.md, block ``chapter4-table``): one
row per claim of the issue, written from the parts' JSON and isochoric.json's merged numbers
(missing parts say so), one function per claim group; the text of the cells' clauses."""

from __future__ import annotations

import functools

import numpy as np

from wetjax import driven_box as box

from .analysis import (
    LOCALITY_QUANTITIES,
    THESIS,
    THESIS_DWELL,
    as_bracket,
    combine,
    dry_checks_verdict,
    load_step_ordering,
    mismatch_resolution,
    part_wall_s,
    phase_verdict,
    pm,
    relaxation_by_amplitude,
    rigid_body,
    sigma_verdict,
    single_seed_verdict,
    statics_verdict,
    stretched_beyond,
)
from .common import setting_values


def seed_spread_text(spread: dict | None) -> str:
    if not spread:
        return ""
    return (f"; ln F_f over the {spread['n']} seeds: sd {spread['sd_log']:.2f}, the thesis's "
            f"1.25e-2 {-spread['z']:.1f} sd below their mean, {spread['at_or_below']} of "
            f"{spread['n']} seeds at or below it, one more seed at or below it with probability "
            f"{spread['p_below']:.2g} (predictive Student-t)")


def freeze_dwell_text(parts: dict) -> str:
    fd = parts.get("freeze_dwell") or {}
    if "jumps" not in fd:
        return ""
    j = fd["jumps"]
    melted = np.asarray(j["fluid"], bool).sum(axis=0)
    solid = fd.get("solid", {})
    temp = np.mean(solid.get("granular_temperature", [np.nan]))
    stretched = np.mean(solid.get("stretched_bridge_fraction", [np.nan]))
    flu = parts.get("fluidization") or {}
    before = ("" if not flu.get("solid") else
              f" (dwell {flu.get('dwell', 0):g}: "
              f"{np.mean(flu['solid'].get('granular_temperature', [np.nan])):.2g})")
    return (f"; solids frozen with dwell {fd['dwell']:g} (at {fd['solid_at']:g}): temperature "
            f"{temp:.2g}{before}, stretched fraction {stretched:.2f}; jumped for {j['dwell']:g}: "
            + ", ".join(f"{m}/{len(j['fluid'])} melted at {a:g}"
                        for a, m in zip(j["amplitudes"], melted, strict=True)))


def dt_check_text(out: dict) -> str:
    check = out.get("F_f_dt_check")
    if not check:
        return ""
    bits = [f"{m}/{r['seeds']} melted at F0 = {a:g}, dt = {r['dt']:g}"
            for r in check["runs"] for a, m in zip(r["amplitudes"], r["melted"], strict=True)]
    return (f"; time step: solids frozen at dt = {check['frozen_dt']:g} jumped for "
            f"{check['dwell']:g}: " + ", ".join(bits))


def statics_text(stat: dict | None) -> str:
    if not stat or not stat.get("xi_gradient"):
        return "; from gradients: not run"
    g = stat["xi_gradient"]
    fl = ", ".join(f"{x:.3g}" for x in g["FL"])
    return (f"; from gradients (quasi-static yield of {g['seeds']} frozen solids at S_c = "
            f"{g['at_rupture_separation']:g}): implicit d ln F / d ln S_c = "
            + (pm(g["value"], g["error"]) if g["error"] is not None else f"{g['value']:.3g}")
            + f" (mechanisms {', '.join(g['mechanisms'])}; yield at F L = {fl})"
            + (f", secant over S_c = {', '.join(f'{x:g}' for x in stat['rupture_separations'])}"
               f" ({stat['xi_secant_seeds']} seeds): {stat['xi_secant']:.2f}"
               if stat.get("xi_secant") is not None else ""))


def dry_checks_text(checks: dict | None) -> str:
    """Row 3's checks of the prefactor: each cause's Delta v_y over seed 0's."""
    if not checks:
        return ""
    ratios = checks["over_seed_0"]
    text = (f"; checks at F0 = {', '.join(f'{a:g}' for a in checks['amplitude'])}, Delta v_y "
            "over seed 0's: " + ", ".join(f"{k.replace('seed 0, ', '')} {v:.2f}"
                                          for k, v in ratios.items()))
    if checks.get("prefactor_seed_error") is not None:
        text += (f"; prefactor at the exponent 0.64 over {len(checks['prefactor_by_seed'])} "
                 f"seeds {pm(checks['prefactor_seed_mean'], checks['prefactor_seed_error'])}")
    if checks.get("damping_log_slope") is not None:
        text += (f"; d ln Delta v_y / d ln damping = {checks['damping_log_slope']:.2f}")
    return text


def row_sizes(out: dict, fsl: list[dict], command: str) -> str:
    """Row 9: F_s L by dwell (the thesis's dwell first, seeds of one L merged where they froze
    on the same plateau), the thesis's quantity (the slope of F = a / L) and the intercept."""
    checks = out.get("FsL_dwell_checks", [])

    def by_l(points):
        merged = {}
        for c in points:
            merged.setdefault((c["L"], round(c["FsL"], 6)), []).append(c)
        return ", ".join(f"L = {L:g}: {pm(cs[0]['FsL'], cs[0]['error'])}"
                         + (f" ({len(cs)} seeds)" if len(cs) > 1 else "")
                         for (L, _), cs in sorted(merged.items()))

    thesis_dwell = [c for c in checks if c["dwell"] == THESIS_DWELL]
    others = [c for c in checks if c["dwell"] != THESIS_DWELL]
    fit = out.get("FsL_fit")
    text = []
    if thesis_dwell:
        text.append(f"with the thesis's dwell {THESIS_DWELL:g}: " + by_l(thesis_dwell))
    if fit:
        text.append(f"fit F_s = a / L over these {fit['points']} points: a = "
                    f"{pm(fit['slope'], fit['slope_error'])} (chi2 per dof "
                    f"{fit['chi2_per_dof']:.1f}; unweighted {fit['slope_unweighted']:.3f})"
                    + (f", with an intercept F_s = {fit['slope_free']:.3f} / L "
                       f"{fit['intercept']:+.2g} +- {fit['intercept_error']:.1g}"
                       if fit.get("intercept") is not None else ""))
    text.append(f"{fsl[0]['protocol']} (one seed): " + by_l(fsl))
    if others:
        text.append("other dwells: " + ", ".join(
            f"L = {c['L']:g} dwell {c['dwell']:g}: {pm(c['FsL'], c['error'])}" for c in others))
    verdict = []
    if fit:
        verdict.append("slope a " + sigma_verdict(fit["slope"], fit["slope_error"],
                                              THESIS["FsL_070"]))
        if fit.get("intercept") is not None:
            # F_s = a / L + b, so F_s L = a + b L: the intercept's sign is F_s L's trend in L
            sig = fit["intercept"] / fit["intercept_error"]
            verdict.append(f"intercept {abs(sig):.0f} sigma from 0: "
                           + ("F_s L falls with L" if sig < -2 else
                              "F_s L rises with L" if sig > 2 else
                              "no trend of F_s L with L resolved"))
    largest = max(thesis_dwell or fsl, key=lambda c: c["L"])
    verdict.append(f"at L = {largest['L']:g}: "
                   + sigma_verdict(largest["FsL"], largest["error"], THESIS["FsL_070"]))
    return ("| 9. F_s L against L (Table 4.3, Fig. 4.28) | 0.148 at phi = 0.70 (the slope of "
            "a linear fit F = a / L over L = 18, 24, 30) | " + "; ".join(text) + " | "
            + "; ".join(verdict) + f" | {command} |")


def row_locality(loc: dict, command: str) -> str:
    """Row 9b: the largest L's fluid over the smallest's at the same F0 L, by stress class."""
    edges = loc["class_edges"]
    # (no "|" in a cell: the classes are named by the range of abs(sin 2 pi x / L))
    names = [f"s {edges[k]:g}-{min(edges[k + 1], 1.0):g}" for k in range(len(edges) - 1)]
    text, off = [], []
    for row in loc["comparison"]:
        if not row["both_fluid"]:
            text.append(f"F0 L = {row['FL']:g}: not fluid at both sizes")
            continue
        bits = []
        for q, label in LOCALITY_QUANTITIES.items():
            r, e = row[q]["ratio"], row[q]["error"]
            cls = [f"{names[k]} {r[k]:.2f} +- {e[k]:.2f}" for k in range(len(r))
                   if np.isfinite(r[k])]
            bits.append(f"{label} " + ", ".join(cls))
            off += [(f"{label} ({names[k]})", row["FL"], r[k], e[k]) for k in range(len(r))
                    if np.isfinite(r[k]) and abs(r[k] - 1.0) > 2.0 * e[k]]
        dv = row["delta_vy_over_L"]
        text.append(f"F0 L = {row['FL']:g}, L = {row['L'][1]:g} over L = {row['L'][0]:g}: "
                    + "; ".join(bits) + f"; Delta v_y / L {dv[0]:.3g} and {dv[1]:.3g}")
    verdict = ("every class mean the same within 2 sigma: the fluid is local" if not off else
               "not local beyond 2 sigma: " + ", ".join(
                   f"{label} x{r:.2f} at F0 L = {fl:g}" for label, fl, r, _ in off[:6]))
    return ("| 9b. locality behind F ~ 1/L (sec. 4.5) | at a fixed F0 L the same local stress, "
            "so (if the rheology is local) the same temperature, shear rate and bridges at every "
            f"L | {loc['runs'][0]['N']}..{loc['runs'][-1]['N']} disks, one seed, t = "
            f"{loc['duration']:g}, last window {loc['window']:g}; class means over the bins "
            "with s = abs(sin 2 pi x / L) in each range; " + "; ".join(text)
            + f" | {verdict} | {command} |")


def command_cell(parts: dict, part: str) -> str:
    """The command cell's entry of one part: its command, setting and wall time."""
    p = parts.get(part) or {}
    return f"`{p.get('command', 'python experiments/chapter4.py --parts ' + part)}` " \
           f"({p.get('setting', 'not run')}, {part_wall_s(p) / 60:.0f} min)"


def relaxation_verdict(ens: dict, bin_differences: list) -> str:
    """Row 1's deviation: the relaxation time at the thesis's Fig. 4.6 amplitudes (our median
    over the solid seeds and its range against the thesis's single run), and whether the solids
    move as one body: every solid replica's late mean drift difference between its first and
    central bins (eq. 4.2's Delta v_y) below the phase criterion's threshold."""
    amp = np.asarray(ens["amplitude"])
    parts = []
    for r in relaxation_by_amplitude(ens):
        inside = r["low"] <= r["thesis"] <= r["high"]
        ran = int(np.sum(np.isclose(amp, r["F0"])))
        parts.append(f"F0 = {r['F0']:.2g}: {r['median']:.0f} ({r['low']:.0f}-{r['high']:.0f}, "
                     f"{r['replicas']} of {ran} seeds solid) vs {r['thesis']:.0f}, "
                     + ("thesis inside the seeds' range" if inside else
                        f"x{r['median'] / r['thesis']:.3g}"))
    rigid = ("" if not bin_differences else
             "; the solids move as one body (bins' drift difference <= "
             f"{max(bin_differences):.2g} < {box.CRITERION.threshold:g})"
             if max(bin_differences) < box.CRITERION.threshold else
             "; a solid's bins drift apart by more than the criterion's "
             f"{box.CRITERION.threshold:g}")
    return ("; ".join(parts) or "no solid replica at the thesis's F0") + rigid


def rows_ensemble(out: dict, parts: dict) -> list[str]:
    """Rows 1 (the transient), 2 (F_c) and 10 (the energy balance), from part ensemble (and
    dt, energy)."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    ens = parts.get("ensemble")
    if not ens:
        return rows
    rel = [r for r in ens["relaxation_time"] if r is not None]
    rb = rigid_body(ens)["solid_replicas"]
    com = [abs(r["com_vy_end"]) for r in rb]
    diff = [abs(r["mean_bin_difference"]) for r in rb]
    mom = [r["momentum_ratio"] for r in rb]
    rows.append("| 1. transient after switch-on (Figs. 4.2-4.6) | solid after Delta t_relax ~ "
                "33-180; the solid drifts as a rigid body | relaxation "
                + (f"{min(rel):.0f}-{max(rel):.0f} (median {np.median(rel):.0f}, "
                   f"{len(rel)} solid replicas)" if rel else "no solid replica")
                + (f"; the solid drifts at a centre-of-mass speed {min(com):.2g}-"
                   f"{max(com):.2g} at the end while its first and central bins differ "
                   f"by <= {max(diff):.2g} on "
                   f"average over the late windows; momentum books: d v_cm/dt over the net "
                   f"drive force per mass = {np.median(mom):.3f} (median; {min(mom):.2g}-"
                   f"{max(mom):.2g} over replicas)" if rb else "")
                + f" | {relaxation_verdict(ens, diff)} | {cmd('ensemble')} |")
    fc = as_bracket(ens.get("F_c"))
    half = as_bracket((parts.get("dt") or {}).get("F_c"))
    rows.append("| 2. F_c from seeds x F0 switched on (Figs. 4.6-4.7) | 8.75e-3 (solid <= "
                "8.5e-3, fluid >= 9e-3) | "
                + (f"solid <= {fc['low']:.4g}, fluid >= {fc['high']:.4g} "
                   f"({ens['seeds']} seeds x {len(set(ens['amplitude']))} F0, N = "
                   f"{ens['N']}, dt = {ens['dt']:g})" if fc else "not bracketed")
                + (f"; at dt/2: solid <= {half['low']:.4g}, fluid >= {half['high']:.4g}"
                   if half else "")
                + " | " + (sigma_verdict(fc["value"], fc["error"], THESIS["F_c"]) if fc else "-")
                + f" | {cmd('ensemble')} |")
    eb = out.get("energy_balance")
    if eb and "power_mismatch_fluid_median" in eb:
        lr = eb.get("long_runs")
        long_text = "" if not lr else (
            f"; long runs (T = {lr['integration_time']:.0f}, {lr['fluid_replicas']} fluid "
            f"replicas): (W_in - W_out) / W_in median "
            f"{lr['relative_difference_fluid_median']:.2g}, max "
            f"{lr['relative_difference_fluid_max']:.2g}, equal to the change of stored "
            f"energy over W_in within the books residual <= "
            f"{lr['books_residual_fluid_max']:.2g}")
        res = mismatch_resolution(parts.get("ensemble") or {})
        resolved = ""
        if res is not None:
            z = res["pooled_mean"] / res["pooled_error"]
            resolved = (f"; the late windows' mismatch is within 2 sigma of a balance in "
                        f"{res['within_2_sigma']} of {res['replicas']} fluid replicas (median "
                        f"error {res['median_error']:.2g}, "
                        f"{res['median_error'] / THESIS['energy_balance']:.0f}x the thesis's "
                        "figure" + (": one replica cannot resolve it" if res["median_error"]
                                    > THESIS["energy_balance"] else "")
                        + f"); pooled {res['pooled_mean']:+.2g} +- {res['pooled_error']:.2g} "
                        f"({z:+.1f} sigma, {res['positive']} of {res['replicas']} positive, "
                        f"chi2 per replica {res['chi2_per_replica']:.2f})")
        wander = (lr or {}).get("wandering")
        verdict = ("books residual (integration error) "
                   f"{lr['books_residual_fluid_max'] / THESIS['energy_balance']:.2f}x the "
                   "thesis's figure over long runs; the integrated mismatch "
                   f"{lr['relative_difference_fluid_median'] / THESIS['energy_balance']:.1f}x"
                   " it (median)"
                   + ("" if not wander else
                      f"; over T >= {wander['from_span']:g} it changes sign "
                      + ", ".join(str(k) for k in wander["sign_changes"])
                      + " times per replica and its median size goes "
                      f"{wander['first_tenth_median']:.2g} -> {wander['last_tenth_median']:.2g}"
                      " from the first to the last tenth (the stored energy wanders about its"
                      " start; bounded, it would fall as 1 / T)")
                   if lr else
                   "books residual "
                   f"{eb['books_residual_fluid_max'] / THESIS['energy_balance']:.1f}x "
                   "the thesis's figure") + resolved
        rows.append("| 10. energy balance of fluid states (App. B) | 5.4e-4 | power "
                    f"injected vs dissipated: median {eb['power_mismatch_fluid_median']:.2g}"
                    f", max {eb['power_mismatch_fluid_max']:.2g} over {eb['replicas']} "
                    "fluid replicas (late windows of the ensemble; includes the change of "
                    "stored energy); books residual (integration error) <= "
                    f"{eb['books_residual_fluid_max']:.2g}{long_text} | {verdict} | "
                    f"{cmd('ensemble')}" + (f", {cmd('energy')}" if lr else "") + " |")
    return rows


def rows_dry(out: dict, parts: dict) -> list[str]:
    """Row 3: the dry power law, at the thesis's N, and the prefactor's checks."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    dry = parts.get("dry")
    if not dry:
        return rows
    f = dry["fit"]
    t = dry["thesis_N"]
    if f is None:
        return [f"| 3. dry viscoelastic disks never solidify (Fig. 4.8) | Delta v_y = 9.24 "
                f"F0^0.64 | not fitted: {dry['fit_reason']} | - | {cmd('dry')} |"]
    rows.append("| 3. dry viscoelastic disks never solidify (Fig. 4.8) | Delta v_y = 9.24 "
                f"F0^0.64 | {pm(f['prefactor'], f['prefactor_error'])} F0^"
                f"{pm(f['exponent'], f['exponent_error'])} ({f['points']} steady points,"
                f" F0 {min(np.asarray(dry['amplitude'])[dry['steady']]):g}-"
                f"{max(dry['amplitude']):g}); at the thesis's N = "
                f"{t['N']} in L = {t['L']:g}: "
                + ", ".join(f"{r:.2f}" for r in t["ratio_to_thesis_law"])
                + " x the thesis law"
                + ("; the same N of unit disks (L = "
                   f"{dry['thesis_N_unit_disks']['L']:.1f}): " + ", ".join(
                       f"{r:.2f}" for r in dry["thesis_N_unit_disks"]["ratio_to_thesis_law"])
                   + " x" if "thesis_N_unit_disks" in dry else "")
                + dry_checks_text(out.get("dry_checks"))
                + " | exponent "
                + sigma_verdict(f["exponent"], f["exponent_error"], 0.64)
                + dry_checks_verdict(out.get("dry_checks"))
                + f" | {cmd('dry')}"
                + (f", {cmd('dry_checks')}" if parts.get("dry_checks") else "") + " |")
    return rows


def rows_loop(out: dict, parts: dict) -> list[str]:
    """Row 4: the hysteresis loop's F_s and F_f, and the longer dwells."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    loop = parts.get("loop")
    if not (loop and loop.get("F_s")):
        return rows
    fs, ff = loop["F_s"], loop.get("F_f")
    held = loop.get("longer_dwell", {})
    rows.append("| 4. hysteresis loop (Figs. 4.24-4.25) | F_s = (8.1 +- 0.1)e-3, F_f = "
                "(1.25 +- 0.05)e-2, ratio 1.54 | "
                f"F_s = {pm(fs['value'], fs['error'])}"
                + (f", F_f = {pm(ff['value'], ff['error'])}, ratio "
                   f"{loop['F_f_over_F_s']:.2f}" if ff else
                   f"; no fluidization up to {np.max(loop['up']['values']):.4g} "
                   f"({len(loop['up']['values'])} plateaus; rupture rate in their last "
                   f"windows <= {np.max(loop['up']['rupture_rate']):.2g} per disk per unit "
                   f"time, bridges per disk {np.min(loop['up']['bridges_per_disk']):.3f}-"
                   f"{np.max(loop['up']['bridges_per_disk']):.3f})")
                + f" (dwell {loop['dwell']:g}, steps {loop['down_step']:g} down / "
                f"{loop['up_step']:g} up); longer dwell ("
                + "; ".join(f"{k} at {v['F0']:.4g} for {v['dwell']:g}: "
                            f"{'held' if v['held'] else 'flipped'}"
                            for k, v in held.items()) + ") | F_s "
                + sigma_verdict(fs["value"], fs["error"], THESIS["F_s"], THESIS["F_s_error"])
                + (", F_f " + sigma_verdict(ff["value"], ff["error"], THESIS["F_f"],
                                            THESIS["F_f_error"]) if ff else
                   f", F_f > {np.max(loop['up']['values']) / THESIS['F_f']:.1f} x the "
                   "thesis's with this slow ramp (row 4b: F_f by protocol)")
                + f" | {cmd('loop')} |")
    return rows


def load_step_verdict(counts: dict) -> str:
    """Row 4b's deviation from :func:`load_step_ordering`'s pairs."""
    n = sum(counts.values())
    if not n:
        return "no two protocols at one dwell with different load steps"
    text = (f"over {n} pairs of load steps at one dwell: the bigger step melts the solid lower "
            f"in {counts['lower']}, higher in {counts['higher']}, not resolved in "
            f"{counts['open']}")
    if counts["lower"] and not counts["higher"]:
        return text + ": F_f depends on the protocol, not on the solid alone (Findings below)"
    return text


def rows_protocols(out: dict, parts: dict) -> list[str]:
    """Row 4b: F_f by protocol, the time-step check and the solids of the longer dwell."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    protos = out.get("F_f_by_protocol") or []
    if not protos:
        return rows
    def show(p):
        ff = p.get("F_f")
        return (f"{p['protocol']}: " + (f"{pm(ff['value'], ff['error'])}" if ff else
                                        f"solid up to {p['solid_up_to']:.4g}"))
    rows.append("| 4b. F_f by protocol (is the solid's strength the protocol's?) | "
                "F_f = (1.25 +- 0.05)e-2 (steps 2e-4, then 1e-3, dwell 1e3) | "
                + "; ".join(show(p) for p in protos)
                + " | " + load_step_verdict(load_step_ordering(protos)) + dt_check_text(out)
                + freeze_dwell_text(parts)
                + " | " + ", ".join(cmd(p) for p in ("fluidization", "thesis_ramp", "jump_dt",
                                                       "freeze_dwell", "thesis_ramp_dwell")
                                    if parts.get(p))
                + " |")
    return rows


def rows_thesis_n(out: dict, parts: dict) -> list[str]:
    """Row 4c: F_s and F_f at the thesis's N, the seeds' spread against the thesis's one
    loop."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    tn = out.get("thesis_N")
    if not tn:
        return rows
    fd = parts.get("freeze_dwell") or {}
    trd = (parts.get("thesis_ramp_dwell") or {}).get("F_f")
    unit, between = "", ""
    frozen = [box.Bracket(b["low"], b["high"]) for b in map(as_bracket, fd.get("solidify") or [])
              if b is not None]
    if frozen:
        b = combine(frozen)  # every seed of the part, not only the first
        low, high = sorted((b["value"], tn["F_s"]["value"]))
        if low < THESIS["F_s"] < high:  # the two readings of the thesis's N bracket it
            between = (f" (unit disks {b['value'] / THESIS['F_s'] - 1:+.0%}: the thesis's "
                       "F_s lies between the two readings of its N)")
        unit = (f"; unit disks (N = {fd.get('N')}), same protocol, dwell {fd['dwell']:g}, "
                f"{b['seeds']} seed(s): F_s = {pm(b['value'], b['error'])}"
                + (f", F_f = {pm(trd['value'], trd['error'])}" if trd else ""))
    fs, ff = tn["F_s"], tn.get("F_f")
    rows.append(
        "| 4c. the thesis's N (disk size) | N = 506 in L = 18: F_s = (8.1 +- 0.1)e-3, F_f = "
        f"(1.25 +- 0.05)e-2 | N = {tn['N']} in L = {tn['L']:g} (mean diameter "
        f"{tn['mean_diameter']:.2f}; A, S_c, f_LB unscaled), down ramp by "
        f"{tn.get('down_step') or float('nan'):g} and the "
        f"thesis's up leg, dwell {tn['dwell']:g}, {tn['seeds']} seed(s): F_s = "
        f"{pm(fs['value'], fs['error'])}, "
        + (f"F_f = {pm(ff['value'], ff['error'])} (ratio {tn['F_f_over_F_s']:.2f}"
           + (f", {ff['seeds']} seed(s) melted" if tn.get("solid_up_to") else "")
           + "; by seed " + ", ".join(f"{b['value']:.4g}" for b in ff["brackets"]) + ")"
           + seed_spread_text(tn.get("F_f_seed_spread"))
           if ff else "no seed melted")
        + "".join(f"; a seed solid up to {v:.4g}" for v in tn.get("solid_up_to") or [])
        + unit + " | F_s " + sigma_verdict(fs["value"], fs["error"], THESIS["F_s"],
                                       THESIS["F_s_error"]) + between
        + (", F_f " + sigma_verdict(ff["value"], ff["error"], THESIS["F_f"], THESIS["F_f_error"])
           + single_seed_verdict(tn.get("F_f_seed_spread"))
           if ff else "") + f" | {cmd('thesis_n')}"
        + (f", {cmd('thesis_n_more')}" if parts.get("thesis_n_more") else "") + " |")
    return rows


def rows_profiles(out: dict, parts: dict) -> list[str]:
    """Rows 5 (the stress profiles at L = 40) and 6 (the stretched-bridge fraction)."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    prof = parts.get("profiles")
    if not prof:
        return rows
    c = prof["checks"]["replicas"]
    solid = [r for r in c if not r["fluid"]]
    fluid = [r for r in c if r["fluid"]]
    bits = [f"{'fluid' if r['fluid'] else 'solid'} F0 = {r['F0']:g}: S_xy sine amplitude "
            f"(+- {r['relative_error']:.1%}) "
            f"{r['ratio_to_eq_4_6']:.3f} x eq. 4.6, {r['ratio_to_momentum_balance']:.3f} x "
            "the integral of n F_y"
            + (f" ({r['ratio_to_momentum_balance_with_rate']:.3f} x that of n F_y - "
               "d(rho U_y)/dt)" if "ratio_to_momentum_balance_with_rate" in r else "")
            for r in c]
    dv = (prof.get("by_window") or {}).get("delta_vy")
    if dv is not None:
        bits.append("Delta v_y by window " + "; ".join(
            ", ".join(f"{v:.3g}" for v in row) for row in dv))
    visc = [r["viscosity"].get("fit_vs_0.84_minus_phi") for r in fluid
            if "viscosity" in r]
    nb = [prof["bridges_per_disk"][k] for k, fl in enumerate(prof["fluid"]) if not fl]
    rows.append(f"| 5. profiles at L = {prof['L']:g} (Figs. 4.9-4.20) | solid: S_xy = n L F0 /"
                " (2 pi) sin(2 pi x / L); ~4 bridges per disk; fluid: eta ~ (0.84 - phi)^-1"
                " | " + "; ".join(bits)
                + (f"; bridges per disk in the solid {nb[0]:.2f}" if nb else "")
                + (f"; eta ~ (0.84 - phi)^({visc[0]['exponent']:.2f} +- "
                   f"{visc[0]['exponent_error']:.2f}) over {visc[0]['points']} bins"
                   if visc and visc[0] else "")
                + " | solid S_xy "
                + ", ".join(sigma_verdict(r["ratio_to_eq_4_6"],
                                          r["ratio_to_eq_4_6"] * r["relative_error"], 1.0)
                            for r in solid)
                + " from eq. 4.6; fluid S_xy "
                + ", ".join(f"{r['ratio_to_momentum_balance'] - 1:+.0%}"
                            + (" (" + sigma_verdict(r["ratio_to_momentum_balance_with_rate"],
                                                    r["ratio_to_momentum_balance_with_rate"]
                                                    * r["relative_error"], 1.0)
                               + " with d(rho U_y)/dt)"
                               if "ratio_to_momentum_balance_with_rate" in r else "")
                            for r in fluid)
                + " from the momentum balance"
                + (f"; viscosity exponent {visc[0]['exponent'] + 1:+.2f} from -1"
                   if visc and visc[0] else "")
                + f" | {cmd('profiles')} |")
    sf = prof["stretched_bridge_fraction"]
    rows.append("| 6. stretched-bridge fraction (Fig. 4.22) | ~0.38 fluid, ~0.24 solid | "
                + ", ".join(f"{'fluid' if fl else 'solid'} {pm(v, e, 3)}" for v, e, fl in
                            zip(sf, prof["stretched_bridge_fraction_error"], prof["fluid"],
                                strict=True))
                + f" (L = {prof['L']:g}); counting only separations > 1e-3 (S_c / 10): "
                + ", ".join(f"{'fluid' if fl else 'solid'} {v:.2f}" for v, fl in
                            zip(stretched_beyond(prof)["0.001"], prof["fluid"],
                                strict=True))
                + " | " + stretched_verdict(sf, prof["stretched_bridge_fraction_error"],
                                            prof["fluid"])
                + thesis_ratio_text(sf, stretched_beyond(prof)["0.001"], prof["fluid"])
                + f" | {cmd('profiles')} |")
    return rows


def stretched_verdict(fraction, error, fluid) -> str:
    """Row 6's deviation: is every fluid state's stretched-bridge fraction above every solid
    one's by more than twice their combined error (the thesis's ordering)?"""
    fl = [(v, e) for v, e, f in zip(fraction, error, fluid, strict=True) if f]
    so = [(v, e) for v, e, f in zip(fraction, error, fluid, strict=True) if not f]
    if not fl or not so:
        return "needs a fluid and a solid state"
    gaps = [(a - b) / np.hypot(ea, eb) if ea or eb else np.sign(a - b) * np.inf
            for a, ea in fl for b, eb in so]
    order = ("fluid > solid as claimed" if min(gaps) > 2 else
             "fluid > solid not resolved (within 2 sigma)" if min(gaps) > -2 else
             "fluid < solid, against the claim")
    return order


def thesis_ratio_text(fraction, beyond_1e3, fluid) -> str:
    """Row 6's magnitudes over the thesis's (~0.38 fluid, ~0.24 solid), counted at contact
    (separation > 0, ours) and beyond S_c / 10 (a tolerance the thesis may have used)."""
    def ratios(values):
        return ", ".join(f"{'fluid' if f else 'solid'} x"
                         f"{v / THESIS['stretched_fluid' if f else 'stretched_solid']:.2g}"
                         for v, f in zip(values, fluid, strict=True))
    return (f"; over the thesis's: {ratios(fraction)} (separation > 0), {ratios(beyond_1e3)}"
            " (> 1e-3)")


def rows_viscosity(out: dict, parts: dict) -> list[str]:
    """Row 5b: the viscosity collapse."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    vc = out.get("viscosity_collapse")
    if not (vc and vc.get("fit_vs_rho_c_minus_rho")):
        return rows
    f, wt = vc["fit_vs_rho_c_minus_rho"], vc["with_temperature"]
    # the pooled fit's own error takes correlated neighbouring bins as independent: the
    # runs' spread is the larger, honest one
    err = max(f["exponent_error"], vc.get("exponent_error_from_runs") or 0.0)
    rows.append(
        f"| 5b. viscosity collapse at L = {vc['L']:g} (Fig. 4.20) | eta ~ (rho_c - rho)^-1 "
        "(a guide line), the local density dominating over T_G | pooled over "
        f"{vc['runs']} runs (phi = {', '.join(f'{p:.2f}' for p in vc['phi'])}; F0 = "
        f"{', '.join(f'{m:g}' for m in vc['fs_multiples'])} x F_s): exponent "
        f"{f['exponent']:.2f} +- {err:.2f} over {vc['points']} bins (runs alone: "
        + ", ".join(f"{e:.2f}" for e in vc["exponent_by_run"])
        + f"; mean {np.mean(vc['exponent_by_run']):.2f} +- "
        f"{vc['exponent_error_from_runs'] or 0.0:.2f}" + _within_run_text(vc, f["exponent"])
        + f"); with T_G as a second variable eta ~ (rho_c - rho)^({wt['exponent_rho']:.2f}"
        f" +- {wt['exponent_rho_error']:.2f}) T_G^({wt['exponent_temperature']:.2f} +- "
        f"{wt['exponent_temperature_error']:.2f}), log scatter {wt['log_scatter']:.2f} "
        f"against {vc['log_scatter_rho_only']:.2f} with the density alone; Delta v_y "
        f"changed by <= {vc['steadiness']:.0%} between the last two windows | "
        + sigma_verdict(f["exponent"], err, -1.0) + "; "
        + ("the density dominates" if wt["log_scatter"] >= DENSITY_DOMINATES
           * vc["log_scatter_rho_only"] else "T_G matters beside the density")
        + f" (T_G takes the log scatter from {vc['log_scatter_rho_only']:.2f} to "
        f"{wt['log_scatter']:.2f})" + f" | {cmd('viscosity')} |")
    return rows


# the density dominates when adding T_G as a second variable removes less than a quarter of
# the log scatter the density alone leaves
DENSITY_DOMINATES = 0.75


def _within_run_text(vc: dict, pooled: float) -> str:
    """Whether the runs' own slopes are shallower than the pooled one beyond 2 sigma (then the
    runs' offsets steepen the pooled fit)."""
    runs, error = np.mean(vc["exponent_by_run"]), vc.get("exponent_error_from_runs")
    if not error:
        return ""
    if abs(runs - pooled) <= 2 * error:
        return ": the runs' slopes agree with the pooled one"
    return (": within one run the slope is shallower, the runs' offsets steepen the pooled one"
            if abs(runs) < abs(pooled) else
            ": within one run the slope is steeper than the pooled one")


def rows_phase(out: dict, parts: dict) -> list[str]:
    """Row 7: the phase diagram."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    ph = parts.get("phase")
    if not ph:
        return rows
    bits = []
    for r in ph["rows"]:
        s_, f_ = r["solidify"], r["fluidize"]
        bits.append(f"phi {r['phi']:.3f}: F_s L = "
                    + (f"{s_[0]['value'] * ph['L']:.3f}" if s_[0] else "-")
                    + ", F_f L = " + (f"{f_[0]['value'] * ph['L']:.3f}" if f_[0] else "-")
                    + ", F_s L(S_c = 0.05) = "
                    + (f"{s_[1]['value'] * ph['L']:.3f}" if s_[1] else "-")
                    + ", F_f L(S_c = 0.05) = "
                    + (f"{f_[1]['value'] * ph['L']:.3f}" if f_[1] else "-"))
    rows.append("| 7. phase diagram (Fig. 4.26) | F_s, F_f rise toward RCP; the S_c = 0.05 "
                "solidification line above the S_c = 0.01 fluidization line | "
                + "; ".join(bits) + f" (L = {ph['L']:g}, one seed, up steps x "
                f"{1 / setting_values(ph['setting']).get('phase_factor', 1):.3f})"
                " | " + phase_verdict(ph) + f" | {cmd('phase')} |")
    return rows


def rows_rupture(out: dict, parts: dict) -> list[str]:
    """Row 8: xi from the S_c sweeps (each dwell) and from the quasi-static gradients."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    rup = parts.get("rupture")
    if not rup:
        return rows
    xi = rup.get("xi_sweep")
    dwell_text = dwell_verdict = ""
    for rd in (parts.get("rupture_dwell") or {}, parts.get("rupture_dwell_thesis") or {}):
        xi2 = rd.get("xi_sweep")
        if not rd.get("F_s"):
            continue
        ratios = [f"{b['value'] / a['value']:.2f}" + (" (a lower bound)" if up else "")
                  for a, b, up in zip(rd["first_F_s"], rd["F_s"], rd["started_solid"],
                                      strict=True) if a and b]
        dwell_text += (f"; again with dwell {rd['dwell']:g} (against dwell "
                       f"{rd['first_dwell']:g}): F_s x " + ", ".join(ratios)
                       + (f", xi = {pm(xi2['exponent'], xi2['exponent_error'])}" if xi2
                          else ""))
        if xi2:
            dwell_verdict += (f"; dwell {rd['dwell']:g}: " + sigma_verdict(
                xi2["exponent"], xi2["exponent_error"], 0.74, 0.03))
    rows.append("| 8. F_s ~ S_c^xi (Fig. 4.27) | xi = 0.74 +- 0.03 | "
                + (f"xi = {pm(xi['exponent'], xi['exponent_error'])} ({xi['points']} S_c "
                   "values, one batched ramp)" if xi else "fewer than 3 brackets")
                + dwell_text + statics_text(parts.get("statics"))
                + " | " + (sigma_verdict(xi["exponent"], xi["exponent_error"], 0.74, 0.03)
                           if xi else "-") + dwell_verdict
                + statics_verdict(parts.get("statics"), xi)
                + f" | {cmd('rupture')}"
                + (f", {cmd('rupture_dwell')}" if parts.get("rupture_dwell") else "")
                + (f", {cmd('rupture_dwell_thesis')}" if parts.get("rupture_dwell_thesis")
                   else "")
                + (f", {cmd('statics')}" if parts.get("statics") else "") + " |")
    return rows


def rows_sizes(out: dict, parts: dict) -> list[str]:
    """Rows 9 (F_s L against L) and 9b (the locality behind F ~ 1/L)."""
    cmd = functools.partial(command_cell, parts)
    rows = []
    fsl = out.get("FsL_by_L") or []
    if fsl:
        rows.append(row_sizes(out, fsl, cmd("sizes")))
    if out.get("locality"):
        rows.append(row_locality(parts["locality"], cmd("locality")))
    return rows


ROW_GROUPS = (rows_ensemble, rows_dry, rows_loop, rows_protocols, rows_thesis_n, rows_profiles,
              rows_viscosity, rows_phase, rows_rupture, rows_sizes)


def claim_order(row: str) -> tuple[int, str]:
    """A row's place in the table: its claim's number, then its letter (4, 4b, 4c, 5, 5b...)."""
    label = row.split(".")[0].lstrip("| ")
    digits = label.rstrip("abcdefgh")
    return int(digits), label[len(digits):]


def readme_rows(out: dict, parts: dict) -> list[str]:
    """One row per claim of the issue, from the parts' JSON (missing parts say so)."""
    rows = [row for group in ROW_GROUPS for row in group(out, parts)]
    # claim order; no cell may hold a "|" (it would split the Markdown cell)
    rows = sorted(rows, key=claim_order)
    assert all(r.count("|") == 6 for r in rows), [r for r in rows if r.count("|") != 6]
    return rows
