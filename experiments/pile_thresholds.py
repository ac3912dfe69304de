"""Figs. 2.7-2.12: yield thresholds g_c of regular wet piles against eq. 2.6/2.7.

    python experiments/pile_thresholds.py          # quick: 2-3 tilts a pile, 0.2% brackets
    python experiments/pile_thresholds.py --full   # theta_c + 10 .. 90 deg, 0.1% brackets
    python experiments/pile_thresholds.py --figures 2.7,2.8   # a subset

Fig. 2.7 isostatic 1-3 layers; 2.8 three layers + one disk (expected on the 1/4 line); 2.9 six
layers + a 7th with two holes + an 8th of one disk (1/8); 2.10 hyperstatic 1-3 layers (1/l,
theta_c = 30 deg); 2.11 hyperstatic 3 layers + 1 disk (near the 1/3 line); 2.12 S_c = 0.1.

Protocol: regular isostatic pile (16 disks a layer, gap 0.125, R = 0.5, L = 18), non-linear
spring A = 1e3, minimal bridges f_LB = 1, S_c = 0.01. Quasi-static loading
(``yielding.Loading``): the pile settles for t = 10 under untilted gravity g with drag b = 0.5,
then the tilt rises to theta in 10 steps over t = 2 with b = 0 (as in the thesis's tilt stage),
then a hold of t_end at theta, b = 0; yield = centre-of-mass runaway by more than half a
diameter (the bridges between floor and first layer are counted alongside). Thresholds by
batched bisection on g, starting from [0.62, 1.41] x the theory value: its first grid
(0.8175, 1.015, 1.2125) and every later one miss the theory value, so where the theory lies in
the final bracket is a measurement, not a grid point. ``--loading sudden`` switches the tilted
gravity on at t = 0 instead: that dynamic loading overshoots and lowers thresholds by up to
13 % near theta_c with b = 0.
Writes figures/pile_thresholds.png and figures/pile_thresholds.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import wetjax as wj  # noqa: E402

wj.enable_float64()
import reporting  # noqa: E402

from wetjax import configurations as scenes  # noqa: E402
from wetjax import theory, yielding  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the initial bracket as multiples of the theory's g_c: wide, and chosen so that no bisection
# grid (3 points an iteration, a factor 4 per iteration) contains the theory value itself
BRACKET = (0.62, 1.41)
MASS = math.pi * 0.25  # a disk of radius 0.5


# (figure, label, builder arguments, gap, S_c, theory line 1/l_eff)
CASES = [
    ("2.7", "isostatic, 1 layer", dict(layers=1), 0.125, 0.01, 1),
    ("2.7", "isostatic, 2 layers", dict(layers=2), 0.125, 0.01, 2),
    ("2.7", "isostatic, 3 layers", dict(layers=3), 0.125, 0.01, 3),
    ("2.8", "isostatic, 3 layers + 1 disk", dict(layers=3, extra_disks=[0]), 0.125, 0.01, 4),
    (
        "2.9",
        "isostatic, 6 layers + 7th with 2 holes + 1 disk",
        dict(layers=7, holes=[(7, 3), (7, 11)], extra_disks=[5]),
        0.125,
        0.01,
        8,
    ),
    ("2.10", "hyperstatic, 1 layer", dict(layers=1), 0.0, 0.01, 1),
    ("2.10", "hyperstatic, 2 layers", dict(layers=2), 0.0, 0.01, 2),
    ("2.10", "hyperstatic, 3 layers", dict(layers=3), 0.0, 0.01, 3),
    ("2.11", "hyperstatic, 3 layers + 1 disk", dict(layers=3, extra_disks=[0]), 0.0, 0.01, 3),
    ("2.12", "isostatic, 1 layer, S_c = 0.1", dict(layers=1), 0.125, 0.1, 1),
    ("2.12", "isostatic, 2 layers, S_c = 0.1", dict(layers=2), 0.125, 0.1, 2),
    ("2.12", "isostatic, 3 layers, S_c = 0.1", dict(layers=3), 0.125, 0.1, 3),
]


def parse(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    reporting.add_force(ap)
    ap.add_argument(
        "--figures",
        default="2.7,2.8,2.9,2.10,2.11,2.12",
        help="comma-separated thesis figures to reproduce",
    )
    ap.add_argument("--tilt-drag", type=float, default=0.0,
                    help="background drag b during the tilt and hold (thesis: 0)")
    ap.add_argument("--loading", choices=("ramp", "sudden"), default="ramp",
                    help="settle untilted, then ramp the tilt (default), or tilt at t = 0")
    ap.add_argument("--tag", default="",
                    help="suffix for the output files; a tagged run leaves the README alone")
    ap.add_argument("--replot", action="store_true",
                    help="redraw the figure and README table from the existing JSON")
    return ap.parse_args(argv)


def replot() -> None:
    """The figure and the README table redrawn from figures/pile_thresholds.json."""
    out = json.load(open(os.path.join(ROOT, "figures", "pile_thresholds.json")))
    reporting.RESULTS.regenerate(os.path.join(ROOT, "figures", "pile_thresholds.png"))
    plot(out)
    write_readme(out)


def header(args, tol: float, t_end: float, loading) -> dict:
    """The JSON's protocol (setting, bracket, loading, command), its points still empty."""
    return {
        "setting": "full" if args.full else "quick",
        "t_end": t_end,
        "tolerance": tol,
        "initial_bracket": list(BRACKET),
        "points": [],
        "tilt_drag": args.tilt_drag,
        "loading": loading._asdict(),
        "command": "python experiments/pile_thresholds.py"
        + (" --full" if args.full else "")
        + (f" --tilt-drag {args.tilt_drag:g}" if args.tilt_drag else "")
        + (" --loading sudden" if args.loading == "sudden" else "")
        + (f" --figures {args.figures}" if args.tag else "")
        + (f" --tag {args.tag}" if args.tag else ""),
    }


def case_tilts(fig_id: str, theta_c: float, full: bool) -> np.ndarray:
    """The tilts (deg) a pile is measured at."""
    if full:
        return np.arange(math.degrees(theta_c) + 10, 91, 5)
    # Fig. 2.12 at the Fig. 2.7 tilts, so every S_c = 0.1 point has its S_c = 0.01 pair
    return (np.array([50.0, 70.0, 90.0]) if fig_id in ("2.7", "2.12")
            else np.array([60.0, 90.0]))


def point(case, theta_c: float, tilt_deg: float, tilt: float, g_theory: float, th,
          dt: float) -> dict:
    """One threshold of a pile against eq. 2.7's line, with its bracket as the error bar."""
    fig_id, label, _, gap, sc, l_eff = case
    measured = theory.normalized_threshold(th.value, tilt, theta_c, MASS)
    # eq. 2.7 is linear in g: the bracket's ends give the deviation's error bar
    dev_low, dev_high = (
        theory.normalized_threshold(g, tilt, theta_c, MASS) * l_eff - 1.0
        for g in (th.low, th.high))
    return {
        "figure": fig_id,
        "case": label,
        "layers_line": l_eff,
        "gap": gap,
        "rupture_separation": sc,
        "theta_c_deg": math.degrees(theta_c),
        "tilt_deg": tilt_deg,
        "g_c": th.value,
        "g_low": th.low,
        "g_high": th.high,
        "g_c_theory": g_theory,
        "normalized": measured,
        "normalized_theory": 1.0 / l_eff,
        "deviation": measured * l_eff - 1.0,
        "deviation_low": dev_low,
        "deviation_high": dev_high,
        # the theory value strictly inside the final bracket: no deviation resolved
        "theory_in_bracket": bool(dev_low < 0.0 < dev_high),
        "runs": th.runs,
        "dt": dt,
        # a threshold at the edge of the initial bracket is not a measurement
        "bracket_edge": bool(th.low <= BRACKET[0] * g_theory * (1 + 1e-12)
                             or th.high >= BRACKET[1] * g_theory * (1 - 1e-12)),
    }


def measure_case(args, case, tol: float, t_end: float, loading) -> list[dict]:
    """All tilts of one pile as one batched bisection on g (tilts x bracket points per
    program), each threshold a point."""
    fig_id, label, build, gap, sc, l_eff = case
    theta_c = theory.critical_angle(0.5, gap)
    tilts = case_tilts(fig_id, theta_c, args.full)
    particles, channel = scenes.regular_pile(gap=gap, **build)
    scene = wj.Scene(channel, bridges="minimal", drag=True, body_forces="gravity")
    tilt = np.radians(tilts.astype(float))
    g_theory = np.array([theory.critical_gravity(l_eff, t, theta_c, MASS) for t in tilt])
    params = wj.Params(
        dt=1e-3, drag=args.tilt_drag, tilt=tilt, rupture_separation=sc, gravity=2.0 * g_theory
    )
    dt = min(1e-3, 0.5 * wj.stability.max_stable_time_step(scene, particles, params))
    params = params.replace(dt=dt)
    found = yielding.bisect_thresholds(
        scene,
        particles,
        params,
        "gravity",
        BRACKET[0] * g_theory,
        BRACKET[1] * g_theory,
        t_end=t_end,
        tolerance=tol,
        points=3,
        loading=loading,
    )
    rows = []
    for k, th in enumerate(found):
        row = point(case, theta_c, float(tilts[k]), float(tilt[k]), float(g_theory[k]), th, dt)
        rows.append(row)
        print(
            f"Fig {fig_id} {label}, theta={tilts[k]:.0f}: g_c = {th.value:.4f} (line "
            f"1/{l_eff}: {g_theory[k]:.4f}), normalized {row['normalized']:.4f} vs "
            f"{1 / l_eff:.4f}, {th.runs} runs",
            flush=True,
        )
    return rows


def _main(argv=None) -> int:
    args = parse(argv)
    reporting.RESULTS.force = args.force
    if args.replot:
        replot()
        return 0
    reporting.RESULTS.check([os.path.join(ROOT, "figures", f"pile_thresholds{args.tag}.{ext}")
                             for ext in ("png", "json")])
    wanted = set(args.figures.split(","))
    started = time.perf_counter()
    tol = 0.001 if args.full else 0.002
    t_end = 20.0 if args.full else 8.0
    loading = (yielding.Loading(settle_time=10.0, ramp_time=2.0, ramp_stages=10)
               if args.loading == "ramp" else yielding.SUDDEN)
    out = header(args, tol, t_end, loading)
    for case in CASES:
        if case[0] in wanted:
            out["points"] += measure_case(args, case, tol, t_end, loading)
    out["wall_seconds"] = time.perf_counter() - started
    plot(out, args.tag)
    reporting.RESULTS.write_json(os.path.join(ROOT, "figures", f"pile_thresholds{args.tag}.json"),
                                 out)
    if not args.tag:
        write_readme(out)
    return 0


def plot(out, tag: str = "") -> None:
    """Normalized thresholds (eq. 2.7) per thesis figure, with the theory lines."""
    figs = sorted({p["figure"] for p in out["points"]},
                  key=lambda f: tuple(int(x) for x in f.split(".")))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = plt.subplots(1, len(figs), figsize=(3.6 * len(figs), 3.6), squeeze=False)
    for ax, fig_id in zip(axes[0], figs, strict=True):
        pts = [p for p in out["points"] if p["figure"] == fig_id]
        for c, case in enumerate(dict.fromkeys(p["case"] for p in pts)):
            sel = [p for p in pts if p["case"] == case]
            color = colors[c % len(colors)]
            ax.axhline(sel[0]["normalized_theory"], lw=0.8, color=color)
            ax.errorbar([p["tilt_deg"] for p in sel], [p["normalized"] for p in sel],
                        yerr=[0.5 * (p["g_high"] - p["g_low"]) / p["g_c"] * p["normalized"]
                              for p in sel], fmt="o", color=color, label=case)
        if fig_id == "2.11":
            ax.axhline(0.25, lw=0.8, ls="--", color="gray", label="1/4 line (not followed)")
        ax.set_title(f"Fig. {fig_id}", fontsize=9)
        ax.set_xlabel("tilt (deg)")
        ax.legend(fontsize=5)
    axes[0][0].set_ylabel("m g_c sin(theta - theta_c) / sin 2theta_c")
    fig.suptitle(f"Yield thresholds of regular wet piles vs eq. 2.7 ({out['setting']})",
                 fontsize=10)
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, os.path.join(ROOT, "figures", f"pile_thresholds{tag}.png"),
                                  dpi=120)
    plt.close(fig)


def _loading_text(out) -> str:
    load = out.get("loading")
    if not load or not load["settle_time"]:
        return "tilted gravity switched on at t = 0"
    return (f"settle {load['settle_time']:g} untilted with b = {load['settle_drag']:g}, tilt "
            f"ramped over {load['ramp_time']:g} in {load['ramp_stages']} steps")


def _deviation_text(p) -> str:
    if "deviation_low" not in p:
        return f"{100 * p['deviation']:+.1f}%"
    half = 50 * (p["deviation_high"] - p["deviation_low"])
    return (f"{100 * p['deviation']:+.2f} +- {half:.2f}%"
            + (" (theory inside)" if p["theory_in_bracket"] else ""))


def write_readme(out) -> None:
    """The Fig. 2.7 rows of the README results table (between the pile-results markers)."""

    lines = [
        f"Generated by `{out['command']}` ({out['setting']} setting, bisection from "
        f"{out.get('initial_bracket', [0.7, 1.3])} x theory to a relative bracket of "
        f"{100 * out['tolerance']:.1f}%, hold t_end = {out['t_end']:g}, drag during tilt and "
        f"hold b = {out.get('tilt_drag', 0.5):g}, loading: {_loading_text(out)}"
        + (f"; {out['wall_seconds'] / 60:.0f} min on one core" if "wall_seconds" in out else "")
        + "):",
        "",
        "| figure | pile | tilt | thesis line 1/l | ours: m g_c sin(theta - theta_c)/"
        "sin 2theta_c | deviation (half bracket) | runs |",
        "|---|---|---|---|---|---|---|",
    ]
    for p in out["points"]:
        lines.append(
            f"| {p['figure']} | {p['case']} | {p['tilt_deg']:.0f} | "
            f"1/{p['layers_line']} = {p['normalized_theory']:.4f} | "
            f"{p['normalized']:.4f}{' (bracket edge)' if p.get('bracket_edge') else ''} | "
            f"{_deviation_text(p)} | {p['runs']} |"
        )
    reporting.replace_readme_block("pile-results", "\n".join(lines),
                                   title="Wet pile thresholds (chapter 2)")


def main(argv=None) -> int:
    return reporting.exit_code(lambda: _main(argv), "pile_thresholds.py")


if __name__ == "__main__":
    sys.exit(main())
