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
        rows.append(f"| Fig. {fig}: {claim} | deviation 0 | {ours} | max {100 * worst:.1f}% | "
                    f"{_cmd(data)} |")
    return rows


def rows() -> list[str]:
    out = []
    demo = _load("demo_pile.json")
    if demo:
        dry = demo["cases"]["dry"]["mean_displacement_per_layer"]
        wet = demo["cases"]["wet"]
        b0, b1 = wet["bridges_between_layers_at_start"], wet["bridges_between_layers_at_end"]
        out.append(
            "| Figs. 2.1-2.2: a dry pile moves as a whole; a wet pile fails at its floor bridges |"
            " qualitative | dry: downhill displacement per layer "
            + " / ".join(f"{v:.2f}" for v in dry.values())
            + f" at t = {demo['t_end']:g}; wet: bridges floor-1 {b0['0-1']} -> {b1['0-1']}, "
            f"1-2 {b0['1-2']} -> {b1['1-2']}, 2-3 {b0['2-3']} -> {b1['2-3']} | as claimed | "
            f"`wetjax demo --out figures` ({demo['setting']}) |")
    piles = _load("pile_thresholds.json")
    if piles:
        out += _pile_rows(piles)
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
            out.append(
                f"| Fig. 2.14: dry bidisperse critical angles, N = {n} | 4.2-8.6 deg, median 5.8 |"
                f" {a.min():.2f}-{a.max():.2f} deg, median {np.median(a):.2f} ({a.size} seeds, "
                f"{100 * inside:.0f}% inside 4.2-8.6) | median {np.median(a) - 5.8:+.2f} deg |"
                f" {_cmd(crit)} |")
    wet = _load("wet_bidisperse.json")
    if wet:
        worst = {sc: max(f[f"max_deviation_from_line_{sc}"] for f in wet["fits"])
                 for sc in ("0.01", "0.1")}
        k01, k1 = wet.get("exponent_range_0.01"), wet.get("exponent_range_0.1")
        out.append(
            f"| Fig. 2.15: wet bidisperse g_c ~ 1/sin(theta - theta_c) | exponent 1 (eq. 2.8) | "
            f"fitted exponents {k01[0]:.2f}-{k01[1]:.2f} (S_c = 0.01), {k1[0]:.2f}-{k1[1]:.2f} "
            f"(S_c = 0.1); points within {100 * worst['0.01']:.0f}% / {100 * worst['0.1']:.0f}%"
            f" of C/sin per configuration ({wet['seeds']} seeds; scatter largest near theta_c, "
            f"as in the thesis) | exponent {min(k01[0], k1[0]) - 1:+.2f} .. "
            f"{max(k01[1], k1[1]) - 1:+.2f} | {_cmd(wet)} |")
        out.append(
            f"| Fig. 2.15: larger S_c, more stable | C(0.1)/C(0.01) > 1 | ratio "
            f"{wet['stability_ratio_min']:.2f} (min) / {wet['stability_ratio_median']:.2f} "
            f"(median) over seeds | as claimed if > 1 | {_cmd(wet)} |")
    grad = _load("threshold_gradients.json")
    if grad:
        for case in grad["cases"]:
            if case.get("method") == "quasi-static":
                out.extend(_quasistatic_rows(case, grad))
                continue
            out.append(
                f"| dg_c/dS_c, {case['case']} | ~0 (Fig. 2.12) | gradient "
                f"{case['gradient']['dg_dSc']:.3f}, finite differences of bisection "
                f"{case['finite_difference_dg_dSc']:.3f} +- "
                f"{case['finite_difference_uncertainty']:.3f} (g_c = {case['gradient']['g_c']:.4f}"
                f"; {case['gradient']['runs']} gradient runs vs "
                f"{case['bisection']['runs'][1]} bisection runs) | "
                + ("agree" if case["agree"] else "DISAGREE") + f" | {_cmd(grad)} |")
    return out


def _quasistatic_rows(case, grad) -> list[str]:
    rows = []
    for pile in case["piles"]:
        pts = pile["points"]
        kinds = [p["mechanism"] for p in pts]
        checks = pile["fd_checks"]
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
            + f"; implicit = FD within {100 * worst:.2g}% | {_cmd(grad)} |")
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


def main() -> int:
    body = [
        "Regenerated by `python experiments/results_table.py` from the figures' JSON files "
        "(each row names the command and setting that produced it).",
        "",
        "| claim | thesis | ours | deviation | command |",
        "|---|---|---|---|---|",
        *rows(),
    ]
    reporting.replace_readme_block("thesis-claims", "\n".join(body),
                                   title="Thesis claims, chapter 2")
    print("\n".join(body))
    return 0


if __name__ == "__main__":
    sys.exit(main())
