"""Fig. 2.7: yield thresholds g_c of isostatic wet piles of 1, 2, 3 layers against eq. 2.6/2.7.

    python experiments/pile_thresholds.py          # quick: 3 tilts, 3% brackets
    python experiments/pile_thresholds.py --full   # 40..90 deg in 5 deg steps, 1% brackets

Protocol: regular isostatic pile (16 disks a layer, gap 0.125, R = 0.5, L = 18), non-linear
spring A = 1e3, minimal bridges f_LB = 1, S_c = 0.01, tilted gravity switched on at t = 0 at
the final angle, background drag b = 0.5 throughout (it removes the settling oscillation, which
the undamped thesis runs keep as thermal motion; a static threshold does not depend on b), run
to t_end; yield = centre-of-mass runaway by more than half a diameter (the bridges between floor
and first layer are counted alongside). Thresholds by batched bisection on g.
Writes figures/pile_thresholds.png and figures/pile_thresholds.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import wetjax as wj  # noqa: E402
from wetjax import scenes, theory, yielding  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    args = ap.parse_args(argv)
    tilts = np.arange(40, 91, 5) if args.full else np.array([50.0, 70.0, 90.0])
    tol = 0.01 if args.full else 0.03
    t_end = 20.0 if args.full else 8.0
    layers_list = (1, 2, 3)
    mass = math.pi * 0.25
    theta_c = theory.critical_angle(0.5, 0.125)
    out = {"setting": "full" if args.full else "quick", "t_end": t_end, "tolerance": tol,
           "theta_c_deg": math.degrees(theta_c), "points": [],
           "command": "python experiments/pile_thresholds.py" + (" --full" if args.full else "")}
    for layers in layers_list:
        particles, channel = scenes.regular_pile(layers)
        scene = wj.Scene(channel, bridges="minimal", drag=True, body_forces="gravity")
        tilt = np.radians(tilts.astype(float))
        g_theory = np.array([theory.critical_gravity(layers, t, theta_c, mass) for t in tilt])
        params = wj.Params(dt=1e-3, drag=0.5, tilt=tilt, rupture_separation=0.01,
                           gravity=2.0 * g_theory)
        guard = wj.stability.max_stable_time_step(scene, particles, params)
        dt = min(1e-3, 0.5 * guard)
        params = params.replace(dt=dt)
        # all tilts of this pile as one batched search (tilts x bracket points per program)
        found = yielding.bisect_thresholds(scene, particles, params, "gravity",
                                           0.7 * g_theory, 1.3 * g_theory, t_end=t_end,
                                           tolerance=tol, points=3)
        for k, th in enumerate(found):
            measured = yielding.normalized(th.value, mass, float(tilt[k]), theta_c)
            row = {"layers": layers, "tilt_deg": float(tilts[k]), "g_c": th.value,
                   "g_low": th.low, "g_high": th.high, "g_c_theory": float(g_theory[k]),
                   "normalized": measured, "normalized_theory": 1.0 / layers,
                   "deviation": measured * layers - 1.0, "runs": th.runs, "dt": dt}
            out["points"].append(row)
            print(f"l={layers} theta={tilts[k]:.0f}: g_c = {th.value:.4f} (theory "
                  f"{g_theory[k]:.4f}), normalized {measured:.4f} vs {1 / layers:.4f}, "
                  f"{th.runs} runs", flush=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    fine = np.linspace(theta_c + 0.05, math.radians(92), 100)
    for layers, color in zip(layers_list, ("red", "blue", "violet"), strict=True):
        pts = [p for p in out["points"] if p["layers"] == layers]
        axes[0].plot(np.degrees(fine), [theory.critical_gravity(layers, t, theta_c, mass)
                                        for t in fine], color=color, label=f"theory l={layers}")
        axes[0].errorbar([p["tilt_deg"] for p in pts], [p["g_c"] for p in pts],
                         yerr=[0.5 * (p["g_high"] - p["g_low"]) for p in pts], fmt="o",
                         color=color)
        axes[1].axhline(1.0 / layers, color=color)
        axes[1].plot([p["tilt_deg"] for p in pts], [p["normalized"] for p in pts], "o",
                     color=color, label=f"l={layers}")
    axes[0].set_ylim(0, 3)
    axes[0].set_xlabel("tilt (deg)")
    axes[0].set_ylabel("g_c")
    axes[1].set_xlabel("tilt (deg)")
    axes[1].set_ylabel("m g_c sin(theta - theta_c) / sin(2 theta_c)")
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"Fig. 2.7: isostatic wet piles, S_c = 0.01 ({out['setting']})")
    fig.tight_layout()
    fig.savefig(os.path.join(ROOT, "figures", "pile_thresholds.png"), dpi=120)
    with open(os.path.join(ROOT, "figures", "pile_thresholds.json"), "w") as f:
        json.dump(out, f, indent=1)
    write_readme(out)
    return 0


def write_readme(out) -> None:
    """The Fig. 2.7 rows of the README results table (between the pile-results markers)."""
    import re

    lines = [f"Generated by `{out['command']}` ({out['setting']} setting, bracket "
             f"{100 * out['tolerance']:.0f}%, t_end = {out['t_end']:g}):", "",
             "| claim (Fig. 2.7) | thesis | ours: m g_c sin(theta - theta_c)/sin 2theta_c "
             "| deviation |", "|---|---|---|---|"]
    for p in out["points"]:
        lines.append(f"| {p['layers']} layer(s), theta = {p['tilt_deg']:.0f} deg | "
                     f"{p['normalized_theory']:.4f} | {p['normalized']:.4f} | "
                     f"{100 * p['deviation']:+.1f}% |")
    body = "\n".join(lines)
    readme = os.path.join(ROOT, "README.md")
    text = open(readme).read()
    block = f"<!-- pile-results:start -->\n{body}\n<!-- pile-results:end -->"
    pattern = r"<!-- pile-results:start -->.*?<!-- pile-results:end -->"
    if re.search(pattern, text, flags=re.S):
        text = re.sub(pattern, lambda _: block, text, flags=re.S)
    else:
        text += f"\n## Wet pile thresholds (chapter 2)\n\n{block}\n"
    with open(readme, "w") as f:
        f.write(text)


if __name__ == "__main__":
    sys.exit(main())
