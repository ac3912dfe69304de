"""The README's table of thesis claims (chapter 2): claim, thesis value, ours, deviation, command.

    python experiments/results_table.py

Reads the JSON files the chapter-2 experiments wrote into figures/ and regenerates the block
between the ``thesis-claims`` markers in README.md. Nothing here is measured: every number comes
from a figure's JSON, whose ``setting`` and ``command`` are quoted in the table.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import reporting

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load(name):
    path = os.path.join(ROOT, "figures", name)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def _cmd(data) -> str:
    return f"`{data['command']}` ({data['setting']})"


def _pile_rows(data) -> list[str]:
    rows = []
    claims = {
        "2.7": "isostatic piles of 1, 2, 3 layers yield on 1/l",
        "2.8": "3 layers + 1 disk yield on the 4-layer line",
        "2.9": "6 layers + 7th with 2 holes + 8th of one disk yield on 1/8",
        "2.10": "hyperstatic piles of 1, 2, 3 layers yield on 1/l",
        "2.11": "hyperstatic 3 layers + 1 disk: near, slightly below 1/3 (not 1/4)",
        "2.12": "S_c = 0.1 gives the same thresholds as S_c = 0.01",
    }
    for fig, claim in claims.items():
        pts = [p for p in data["points"] if p["figure"] == fig]
        if not pts:
            continue
        dev = np.array([p["deviation"] for p in pts])
        lines = sorted({f"1/{p['layers_line']}" for p in pts})
        edge = any(p.get("bracket_edge") for p in pts)
        ours = (f"{dev.min() * 100:+.2f} .. {dev.max() * 100:+.2f}% from {', '.join(lines)} "
                f"({len(pts)} points)" + (", some at the bracket edge" if edge else ""))
        if all("deviation_low" in p for p in pts):
            half = max(50 * (p["deviation_high"] - p["deviation_low"]) for p in pts)
            inside = sum(p["theory_in_bracket"] for p in pts)
            ours += (f", each +- <= {half:.2f}% (half its final bracket); the theory inside the "
                     f"bracket at {inside} of {len(pts)}")
        if fig == "2.12":
            ref = {(p["case"].split(",")[1].strip(), p["tilt_deg"]): p["g_c"]
                   for p in data["points"] if p["figure"] == "2.7"}
            ratios = [p["g_c"] / ref[(p["case"].split(",")[1].strip(), p["tilt_deg"])]
                      for p in pts if (p["case"].split(",")[1].strip(), p["tilt_deg"]) in ref]
            if ratios:
                ours += (f"; g_c(0.1)/g_c(0.01) = {min(ratios):.4f} .. {max(ratios):.4f} over "
                         f"{len(ratios)} pairs")
        worst = float(np.max(np.abs(dev)))
        verdict = f"max {100 * worst:.1f}% from the line"
        if fig == "2.11":
            # 1/4 lies 25 % below the 1/3 line: nearer 1/3 while the deviation is above -12.5 %
            below = int(np.sum(dev < 0))
            nearer = int(np.sum(dev > -0.125))
            verdict += (f"; below 1/3 at {below} of {len(pts)}, nearer 1/3 than 1/4 at "
                        f"{nearer} of {len(pts)}")
        if fig == "2.12" and ratios:
            same = max(abs(r - 1) for r in ratios)
            verdict += f"; S_c = 0.1 and 0.01 thresholds within {100 * same:.2g}% of each other"
        rows.append(f"| Fig. {fig}: {claim} | deviation 0 | {ours} | {verdict} | "
                    f"{_cmd(data)} |")
    return rows


def _bootstrap_median(values, resamples: int = 4000) -> tuple[float, float]:
    """95 % range of the median of ``values`` over bootstrap resamples (numpy seed 0)."""
    rng = np.random.default_rng(0)
    picks = rng.integers(0, len(values), size=(resamples, len(values)))
    medians = np.median(np.asarray(values)[picks], axis=1)
    return float(np.percentile(medians, 2.5)), float(np.percentile(medians, 97.5))


def _demo_row(demo) -> str:
    dry = demo["cases"]["dry"]["mean_displacement_per_layer"]
    wet = demo["cases"]["wet"]
    b0, b1 = wet["bridges_between_layers_at_start"], wet["bridges_between_layers_at_end"]
    return (
        "| Figs. 2.1-2.2: a dry pile moves as a whole; a wet pile fails at its floor bridges |"
        " qualitative | dry: downhill displacement per layer "
        + " / ".join(f"{v:.2f}" for v in dry.values())
        + f" at t = {demo['t_end']:g}; wet: bridges floor-1 {b0['0-1']} -> {b1['0-1']}, "
        f"1-2 {b0['1-2']} -> {b1['1-2']}, 2-3 {b0['2-3']} -> {b1['2-3']} | "
        f"{_demo_verdict(dry, b0, b1)} | `wetjax demo --out figures` ({demo['setting']}) |")


def _demo_verdict(dry: dict, start: dict, end: dict) -> str:
    """Figs. 2.1-2.2 measured: the dry layers' downhill displacements spread (max - min over
    their mean; 'as a whole' within 10%), and which layer interface of the wet pile lost the
    largest share of its bridges (the claim: the floor's, 0-1)."""
    d = np.array(list(dry.values()), dtype=float)
    spread = (d.max() - d.min()) / d.mean()
    lost = {k: 1 - end[k] / start[k] for k in start if start[k]}
    worst = max(lost, key=lost.get)
    whole = spread <= 0.1
    floor = worst == "0-1" and all(lost["0-1"] > v for k, v in lost.items() if k != "0-1")
    return ("as claimed" if whole and floor else "not as claimed") + (
        f": dry layers within {100 * spread:.0f}% of their mean displacement; the wet pile "
        f"lost {100 * lost[worst]:.0f}% of its {worst} bridges, "
        + ", ".join(f"{100 * v:.0f}% at {k}" for k, v in lost.items() if k != worst))


def _critical_angle_rows() -> list[str]:
    """Fig. 2.14 per ensemble size, from the main run and the tagged N = 300 run."""
    out = []
    seen = set()
    for name in ("critical_angles.json", "critical_angles_n300.json"):
        crit = _load(name)
        if not crit:
            continue
        for n, ens in crit["ensembles"].items():
            if n in seen:  # a tagged file only fills sizes the main run lacks
                continue
            seen.add(n)
            a = np.asarray(ens["critical_angles_deg"])
            inside = float(np.mean((a >= 4.2) & (a <= 8.6)))
            lo, hi = _bootstrap_median(a)
            out.append(
                f"| Fig. 2.14: dry bidisperse critical angles, N = {n} | 4.2-8.6 deg, median 5.8 |"
                f" {a.min():.2f}-{a.max():.2f} deg, median {np.median(a):.2f} (bootstrap 95 %: "
                f"{lo:.2f}-{hi:.2f}; {a.size} seeds, {100 * inside:.0f}% inside 4.2-8.6) | "
                f"median {np.median(a) - 5.8:+.2f} deg ({lo - 5.8:+.2f} .. {hi - 5.8:+.2f}) |"
                f" {_cmd(crit)} |")
    return out


def _com_path_row(path) -> str:
    parts = [f"{r['tilt_deg']:g} deg: moved {r['downhill_displacement']:.3g} downhill, "
             + ("ran away" if r["ran_away"] else
                f"then jiggled within {max(r['late_range']):.1e} over the hold's second "
                "half") for r in path["tilted"]]
    held = [r for r in path["tilted"] if r["tilt_deg"] == 4.0]
    dev = (f"creep {held[0]['downhill_displacement']:.3g} vs the thesis's ~3"
           if held and not held[0]["ran_away"] else "see figure")
    return (
        f"| Fig. 2.13: the centre of mass of a dry N = 200 pile (g = 0.15) creeps and then "
        f"jiggles in place below theta_c (4 deg) | from (9, 5) after sedimentation to "
        f"(6.07, 9.8), then jiggles | {'; '.join(parts)} (held for t = "
        f"{path['hold_time']:g}) | {dev} | {_cmd(path)} |")


def _observation_rows(seen_at) -> list[str]:
    out = []
    for n, ens in seen_at["ensembles"].items():
        by = ens["by_time"]
        medians = ", ".join(f"t = {t}: {row['median_deg']:g}" for t, row in by.items())
        first, last = list(by.values())[0], list(by.values())[-1]
        lower = sum(a is not None and b is not None and b < a for a, b in
                    zip(first["critical_angles_deg"], last["critical_angles_deg"],
                        strict=True))
        step = seen_at["grid_deg"][1] - seen_at["grid_deg"][0]
        shifts = np.array([b - a for a, b in zip(first["critical_angles_deg"],
                                                 last["critical_angles_deg"], strict=True)
                           if a is not None and b is not None], float)
        sem = shifts.std(ddof=1) / np.sqrt(shifts.size) if shifts.size > 1 else np.nan
        out.append(
            f"| Fig. 2.14's observation time: the same N = {n} piles watched longer | "
            f"thesis watches t > 1000 | median theta_c (grid step {step:g} deg) {medians}; "
            f"{lower} of {len(first['critical_angles_deg'])} piles yield at a lower tilt "
            f"by t = {list(by)[-1]} than by t = {list(by)[0]} | median shift "
            f"{last['median_deg'] - first['median_deg']:+.2f} deg; per-pile shift "
            f"{shifts.mean():+.2f} +- {sem:.2f} deg (mean, standard error over "
            f"{shifts.size} piles) | {_cmd(seen_at)} |")
    return out


def _scatter_near_critical_text(wet) -> str:
    """In how many of the per-pile fits the point farthest from C / sin(theta - theta_c) is
    the tilt closest to theta_c (the thesis: the scatter is largest there)."""
    hits = total = 0
    for fit in wet["fits"]:
        for sc in ("0.01", "0.1"):
            pts = [p for p in wet["points"] if p["seed"] == fit["seed"]
                   and f"{p['rupture_separation']:g}" == sc]
            if len(pts) < 2:
                continue
            dev = [abs(p["g_c"] * p["sin_reduced"] / fit[f"C_{sc}"] - 1) for p in pts]
            closest = min(range(len(pts)), key=lambda k: pts[k]["sin_reduced"])
            hits += int(np.argmax(dev) == closest)
            total += 1
    return (f" (largest at the tilt closest to theta_c in {hits} of {total} fits)" if total
            else "")


def _wet_rows(wet) -> list[str]:
    worst = {sc: max(f[f"max_deviation_from_line_{sc}"] for f in wet["fits"])
             for sc in ("0.01", "0.1")}
    k01, k1 = wet.get("exponent_range_0.01"), wet.get("exponent_range_0.1")
    mean = {}
    for sc in ("0.01", "0.1"):
        k = np.array([f[f"exponent_{sc}"] for f in wet["fits"]])
        mean[sc] = (k.mean(), k.std(ddof=1) / np.sqrt(k.size) if k.size > 1 else np.nan)
    tilts = len(wet.get("offsets_deg", [])) or len(wet["points"]) // (2 * wet["seeds"])
    return [
        f"| Fig. 2.15: wet bidisperse g_c ~ 1/sin(theta - theta_c) | exponent 1 (eq. 2.8) | "
        f"fitted exponents {k01[0]:.2f}-{k01[1]:.2f} (S_c = 0.01), {k1[0]:.2f}-{k1[1]:.2f} "
        f"(S_c = 0.1), each a fit to {tilts} tilts of one pile; mean over the "
        f"{wet['seeds']} piles {mean['0.01'][0]:.2f} +- {mean['0.01'][1]:.2f} and "
        f"{mean['0.1'][0]:.2f} +- {mean['0.1'][1]:.2f} (standard errors)"
        + (f", without each pile's tilt closest to theta_c "
           f"{wet['exponent_mean_0.01_without_closest'][0]:.2f} +- "
           f"{wet['exponent_mean_0.01_without_closest'][1]:.2f} and "
           f"{wet['exponent_mean_0.1_without_closest'][0]:.2f} +- "
           f"{wet['exponent_mean_0.1_without_closest'][1]:.2f}"
           if "exponent_mean_0.1_without_closest" in wet else "") + "; points within "
        f"{100 * worst['0.01']:.0f}% / {100 * worst['0.1']:.0f}% of C/sin per configuration"
        + _scatter_near_critical_text(wet) + " | mean exponent "
        f"{mean['0.01'][0] - 1:+.2f} +- {mean['0.01'][1]:.2f} / {mean['0.1'][0] - 1:+.2f} "
        f"+- {mean['0.1'][1]:.2f} | {_cmd(wet)} |",
        f"| Fig. 2.15: larger S_c, more stable | C(0.1)/C(0.01) > 1 | ratio "
        f"{wet['stability_ratio_min']:.2f} (min) / {wet['stability_ratio_median']:.2f} "
        f"(median) over seeds | "
        + ("as claimed: > 1 for every seed" if wet["stability_ratio_min"] > 1 else
           "not as claimed: <= 1 for some seed")
        + f" | {_cmd(wet)} |"]


# a start recovers S_c when its converged fit lies this close (relative): the thresholds'
# bisection (1e-3 relative in g_c) over d ln g_c / d ln S_c ~ 0.4 leaves ~0.25 %
CALIBRATION_RECOVERY = 0.01


def _calibration_rows(fit) -> list[str]:
    out = []
    for pile in fit["piles"]:
        runs = "; ".join(f"from {f['start']:g}: {f['found']:.5g} ({f['stopped']}, "
                         f"{f['evaluations']} evaluations)" for f in pile["fits"])
        good = [f for f in pile["fits"]
                if f["converged"] and abs(f["relative_error"]) <= CALIBRATION_RECOVERY]
        worst = max((abs(f["relative_error"]) for f in good), default=float("nan"))
        out.append(
            f"| calibration: S_c of a wet bidisperse pile (N = {pile['n']}, seed "
            f"{pile['seed']}) from its quasi-static g_c(theta) at "
            f"{len(fit['tilts_deg'])} tilts | (not in the thesis) | true S_c "
            f"{fit['truth']:g}; {runs} | {len(good)} of {len(pile['fits'])} starts "
            f"recovered it to {100 * CALIBRATION_RECOVERY:g}%"
            + (f" (worst {100 * worst:.2g}%)" if good else "")
            + f" | {_cmd(fit)} |")
    return out


def _gradient_rows(grad) -> list[str]:
    out = []
    for case in grad["cases"]:
        if case.get("method") == "quasi-static":
            out.extend(_quasistatic_rows(case, grad))
        elif case.get("method") == "quasi-static regular":
            out.append(_quasistatic_regular_row(case, grad))
        else:
            out.append(_dynamic_gradient_row(case, grad))
    return out


def rows() -> list[str]:
    """The chapter-2 claim rows, from each experiment's JSON that exists."""
    out = []
    demo = _load("demo_pile.json")
    if demo:
        out.append(_demo_row(demo))
    piles = _load("pile_thresholds.json")
    if piles:
        out += _pile_rows(piles)
    out += _critical_angle_rows()
    path = _load("critical_angles_com_path.json")
    if path:
        out.append(_com_path_row(path))
    seen_at = _load("critical_angles_observation.json")
    if seen_at:
        out += _observation_rows(seen_at)
    wet = _load("wet_bidisperse.json")
    if wet:
        out += _wet_rows(wet)
    fit = _load("calibrate_rupture.json")
    if fit:
        out += _calibration_rows(fit)
    grad = _load("threshold_gradients.json")
    if grad:
        out += _gradient_rows(grad)
    return out


def _dynamic_gradient_row(case, grad) -> str:
    fd, err = case["finite_difference_dg_dSc"], case["finite_difference_uncertainty"]
    steps = "; ".join(f"h = {d['step']:g}: {d['dg_dSc']:.3f} +- {d['uncertainty']:.3f}"
                      for d in case.get("central_differences", []))
    how = case.get("finite_difference_method", "central difference")
    verdict = ("gradient and FD " + ("agree" if case["agree"] else "DISAGREE")
               + (f"; FD {abs(fd) / err:.0f} error bars from 0" if err > 0 else ""))
    return (f"| dg_c/dS_c, {case['case']} (dynamic creep criterion: Hertz, smoothed bridge) | "
            f"~0 (Fig. 2.12) | gradient {case['gradient']['dg_dSc']:.3f} (Newton g_c = "
            f"{case['gradient']['g_c']:.4f}, {case['gradient']['runs']} gradient runs); finite "
            f"differences of bisection thresholds (to "
            f"{case.get('bisection_tolerance', 0.01):g} relative) {fd:.3f} +- {err:.3f} ({how}"
            + (f"; {steps}" if steps else "") + f") | {verdict} | {_cmd(grad)} |")


def _quasistatic_regular_row(case, grad) -> str:
    pts = case["points"]
    folds = sum(p["mechanism"] == "fold" for p in pts)
    fd = case["finite_difference"]
    g = [p["g_c"] for p in pts]
    return (f"| dg_c/dS_c, {case['case']} (quasi-static, the thesis's laws) | ~0 (Fig. 2.12) | "
            f"{folds} of {len(pts)} thresholds at S_c = {pts[0]['S_c']:g} .. {pts[-1]['S_c']:g} "
            f"end in a fold (dg_c/dS_c = 0 exactly), g_c = {min(g):.7f} .. {max(g):.7f} "
            f"(eq. 2.7: {case['g_c_theory']:.7f}, {100 * case['deviation_from_theory']:+.4f}%,"
            f" bracket +- {0.5 * (fd['bracket'][1] - fd['bracket'][0]):.1e}); central "
            f"difference at S_c = {fd['S_c']:g}, h = {fd['step']:g}: {fd['dg_dSc']:.2g} +- "
            f"{fd['uncertainty']:.1g} | "
            + ("0 as claimed" if abs(fd["dg_dSc"]) <= 2 * fd["uncertainty"] else "NOT 0")
            + f" | {_cmd(grad)} |")


FD_AGREEMENT = 0.01  # a central difference inside one smooth piece agrees to well below 1 %


def _quasistatic_rows(case, grad) -> list[str]:
    rows = []
    for pile in case["piles"]:
        pts = pile["points"]
        kinds = [p["mechanism"] for p in pts]
        checks = pile["fd_checks"]
        if not checks:
            continue
        inside = [c for c in checks if c.get("same_critical_bridge", True)]
        worst = max((c["relative_difference"] for c in inside), default=float("nan"))
        check_text = "; ".join(f"S_c = {c['S_c']:g}: {c['implicit']:.4g} vs FD "
                               f"{c['finite_difference']:.4g} (h = {c.get('step', 5e-4):g}"
                               + ("" if c.get("same_critical_bridge", True) else
                                  ", across a jump")
                               + ")" for c in checks)
        rows.append(
            f"| dg_c/dS_c, {case['case']}, seed {pile['seed']} (quasi-static) | > 0 (Fig. 2.15) "
            f"| g_c {pts[0]['g_c']:.4f} -> {pts[-1]['g_c']:.4f} over S_c {pts[0]['S_c']:g} -> "
            f"{pts[-1]['S_c']:g}, slope {pile['least_squares_slope']:.3f}; "
            f"{kinds.count('rupture')} of {len(pts)} thresholds rupture-triggered (local "
            f"derivative > 0), {kinds.count('fold')} folds (local derivative 0); implicit vs "
            f"central differences: {check_text} | "
            + ("positive as claimed" if pile["least_squares_slope"] > 0 else "NOT positive")
            + (f"; implicit = FD within {100 * worst:.2g}%" if worst <= FD_AGREEMENT else
               f"; implicit and FD differ by {100 * worst:.2g}%" if worst == worst else
               "; no FD check inside one smooth piece")
            + " where the piece is wider than h | " + f"{_cmd(grad)} |")
    avg = case.get("seed_average")
    if avg and avg["seeds"] > 1:
        rows.append(
            f"| dg_c/dS_c, {case['case']}, {avg['seeds']} seeds (quasi-static) | > 0 (Fig. 2.15)"
            f" | slope of the seed-averaged g_c(S_c) {avg['slope_of_mean']:.2f} +- "
            f"{avg['slope_sem']:.2f}; seed average of the implicit derivatives (over seeds and "
            f"the {len(avg['S_c'])} S_c) {avg['mean_implicit']:.2f} +- {avg['implicit_sem']:.2f}"
            f" ({avg['thresholds'] - avg['folds']} of {avg['thresholds']} thresholds "
            f"rupture-triggered; +- one standard error over seeds) | "
            + ("positive as claimed" if avg["slope_of_mean"] > 2 * avg["slope_sem"]
               else "NOT resolved from 0")
            + f"; slope - implicit = {avg['difference']:+.2f} +- {avg['difference_sem']:.2f} | "
            f"{_cmd(grad)} |")
    for pile in case["piles"]:
        if "bisection_only" not in pile:
            continue
        b, n = pile["bisection_only"], pile["newton"]
        rows.append(
            f"| gradient threshold finding, {case['case']}, seed {pile['seed']} | fewer runs "
            f"than bisection, same threshold | ruptures located by Newton on s_k(x*(g)) = S_c: "
            f"g_c = {n['g_c']:.7f} in {n['minimisations']} minimisations; bisection to 1e-6: "
            f"{b['g_c']:.7f} in {b['minimisations']} | "
            f"{abs(n['g_c'] / b['g_c'] - 1):.1e} relative; "
            + ("fewer" if n["minimisations"] < b["minimisations"] else "NOT fewer")
            + f" minimisations | {_cmd(grad)} |")
    return rows


def wall_times() -> list[str]:
    """The wall time of each chapter-2 experiment, as its JSON recorded it (one core)."""
    def minutes(seconds):
        return f"{seconds / 60:.0f} min" if seconds >= 90 else f"{seconds:.0f} s"

    out = []
    spans = {
        "pile_thresholds.json": lambda d: d.get("wall_seconds"),
        "critical_angles.json": lambda d: sum(e["preparation_seconds"] + e["search_seconds"]
                                              for e in d["ensembles"].values()),
        "critical_angles_observation.json": lambda d: sum(e["seconds"]
                                                          for e in d["ensembles"].values()),
        "critical_angles_com_path.json": lambda d: d.get("seconds"),
        "wet_bidisperse.json": lambda d: d["preparation_seconds"] + d["critical_angle_seconds"]
        + sum(v for k, v in d.items() if k.startswith("search_seconds")),
        "threshold_gradients.json": lambda d: d["seconds"] + (d.get("rerun") or {}).get(
            "earlier_seconds", 0.0),
        "calibrate_rupture.json": lambda d: d.get("seconds"),
    }
    for name, span in spans.items():
        data = _load(name)
        seconds = span(data) if data else None
        if seconds:
            out.append(f"- {_cmd(data)}: {minutes(seconds)}")
    return out


def main() -> int:
    body = [
        "Regenerated by `python experiments/results_table.py` from the figures' JSON files "
        "(each row names the command and setting that produced it).",
        "",
        "| claim | thesis | ours | deviation | command |",
        "|---|---|---|---|---|",
        *rows(),
        "",
        "Wall times on this 2-core VM (one core each, usually with another job on the other; "
        "a rerun of part of an experiment counts its earlier part too):",
        "",
        *wall_times(),
    ]
    reporting.replace_readme_block("thesis-claims", "\n".join(body),
                                   title="Thesis claims, chapter 2")
    print("\n".join(body))
    return 0


if __name__ == "__main__":
    sys.exit(main())
