"""Fig. 2.15: yield thresholds g_c of wet bidisperse piles against 1/sin(theta - theta_c),
for S_c = 0.01 and 0.1, one critical angle theta_c per configuration.

    python experiments/wet_bidisperse.py          # quick: 4 seeds, 3 tilts, shortened protocol
    python experiments/wet_bidisperse.py --full   # 9 seeds (thesis), 6 tilts, Table 2.1 times
    python experiments/wet_bidisperse.py --seeds 9 --offsets 2,4,8,16,36   # quick protocol,
        # the thesis's 9 seeds at 5 tilts (~3 h on one core)

Protocol (section 2.4, Table 2.1): each seed's pile is prepared with
``protocols.sedimented_pile`` (RSA, equilibration, sedimentation under g = 0.3 with b = 0.5,
then with bridges f_LB = 1, floor disks immobilized). Its own theta_c is measured dry on the same
configuration (``yielding.critical_angles``: g = 0.15, b = 0). Then gravity g is tilted to
theta = theta_c + offset at once with b = 0 (the thesis's inclination stage) and g_c is found by
batched geometric bisection (seeds x offsets x 3 points per program); yield = centre-of-mass
runaway by more than half a diameter within t_end.
There is no closed theory for disordered piles: the line is the scaling of eq. 2.8,
g_c = C / sin(theta - theta_c), with C fitted per configuration; the JSON holds per point the
normalized threshold m g_c sin(theta - theta_c) / sin(2 theta_c) of eq. 2.7 (m = mean disk mass)
and its effective layer number 1 / normalized, and the S_c = 0.1 / 0.01 threshold ratios.
Writes figures/wet_bidisperse.png and figures/wet_bidisperse.json.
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
import reporting  # noqa: E402

import wetjax as wj  # noqa: E402

wj.enable_float64()
from wetjax import protocols, theory, yielding  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUPTURE_SEPARATIONS = (0.01, 0.1)


def parse(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    reporting.add_force(ap)
    ap.add_argument("--replot", action="store_true",
                    help="recompute the fits and redraw from figures/wet_bidisperse.json")
    ap.add_argument("--seeds", type=int, default=None,
                    help="piles (quick 4, full 9 as in the thesis)")
    ap.add_argument("--offsets", default="",
                    help="comma-separated tilts above theta_c in degrees (quick 4,12,36)")
    return ap.parse_args(argv)


def replot(files) -> None:
    """The fits recomputed and the figure redrawn from the JSON."""
    # the figure is a view of the JSON; the JSON's fits are replaced only when told to
    reporting.RESULTS.regenerate(files[0])
    reporting.RESULTS.check(files[1])
    out = json.load(open(files[1]))
    summarize(out)
    plot(out)
    reporting.RESULTS.write_json(files[1], out)


def protocol(args) -> dict:
    """The setting's sizes, times and tolerances, with --seeds and --offsets applied."""
    if args.full:
        n, seeds, times, offsets_deg = 200, 9, (67.0, 133.0, 200.0), (2, 4, 8, 16, 32, 60)
        t_tilt, t_end, tol_angle, tol_g = 300.0, 100.0, 0.03, 0.02
    else:
        n, seeds, times, offsets_deg = 200, 4, (5.0, 35.0, 50.0), (4, 12, 36)
        t_tilt, t_end, tol_angle, tol_g = 40.0, 20.0, 0.06, 0.06
    if args.seeds is not None:
        if args.seeds < 1:
            raise SystemExit("wet_bidisperse.py: error: --seeds must be >= 1")
        seeds = args.seeds
    if args.offsets:
        offsets_deg = tuple(float(v) for v in args.offsets.split(","))
    return {"setting": "full" if args.full else "quick", "n": n, "seeds": seeds,
            "offsets_deg": list(offsets_deg),
            "preparation_times": times, "t_end_tilt": t_tilt, "t_end": t_end,
            "tolerance_angle": tol_angle, "tolerance_gravity": tol_g,
            "command": "python experiments/wet_bidisperse.py" + (" --full" if args.full else "")
            + (f" --seeds {args.seeds}" if args.seeds is not None else "")
            + (f" --offsets {args.offsets}" if args.offsets else ""),
            "configurations": [], "points": []}


def prepare(out) -> tuple[list, list]:
    """Each seed's pile (Table 2.1) and its dry critical angle theta_c, into the JSON's
    configurations."""
    t0 = time.perf_counter()
    piles = [protocols.sedimented_pile(out["n"], seed=k, bridges=True,
                                       times=out["preparation_times"])
             for k in range(out["seeds"])]
    out["preparation_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    angles = yielding.critical_angles(piles, t_end=out["t_end_tilt"],
                                      tolerance=out["tolerance_angle"])
    out["critical_angle_seconds"] = time.perf_counter() - t0
    out["mean_mass"] = float(np.mean(np.pi * piles[0][0].radius ** 2))
    for k, ((p, _), th) in enumerate(zip(piles, angles, strict=True)):
        out["configurations"].append({"seed": k, "theta_c_deg": math.degrees(th.value),
                                      "theta_c_bracket_deg": [math.degrees(th.low),
                                                              math.degrees(th.high)],
                                      "floor_disks": int(np.sum(~p.mobile))})
        print(f"seed {k}: theta_c = {math.degrees(th.value):.2f} deg", flush=True)
    return piles, angles


def search(out, piles, angles) -> None:
    """g_c at every seed x offset for each S_c, one batched geometric bisection per S_c, into
    the JSON's points."""
    scene = wj.Scene(yielding.common_channel(piles), bridges="minimal", drag=True,
                     body_forces="gravity")
    offsets = np.radians(np.asarray(out["offsets_deg"], float))
    theta_c = np.array([th.value for th in angles])
    tilt = (theta_c[:, None] + offsets[None, :]).reshape(-1)
    configs = [p for p, _ in piles for _ in offsets]
    sin_off = np.sin(np.tile(offsets, out["seeds"]))
    for sc in RUPTURE_SEPARATIONS:
        params = wj.Params(dt=5e-4, drag=0.0, tilt=tilt, rupture_separation=sc,
                           gravity=np.zeros(tilt.size))
        low, high = 0.01 / sin_off, 0.4 / sin_off  # C ~ 0.02-0.1 in a first probe
        t0 = time.perf_counter()
        found = yielding.bisect_thresholds(scene, configs, params, "gravity", low, high,
                                           t_end=out["t_end"], tolerance=out["tolerance_gravity"],
                                           points=3, spacing="geometric")
        seconds = time.perf_counter() - t0
        for j, th in enumerate(found):
            k, o = divmod(j, offsets.size)
            tc = float(theta_c[k])
            normalized = theory.normalized_threshold(th.value, float(tilt[j]), tc,
                                                     out["mean_mass"])
            out["points"].append({
                "seed": k, "rupture_separation": sc, "theta_c_deg": math.degrees(tc),
                "tilt_deg": math.degrees(float(tilt[j])), "sin_reduced": float(sin_off[j]),
                "g_c": th.value, "g_low": th.low, "g_high": th.high,
                "normalized": normalized, "effective_layers": 1.0 / normalized,
                "runs": th.runs,
                "bracket_edge": bool(th.low <= low[j] * (1 + 1e-12)
                                     or th.high >= high[j] * (1 - 1e-12))})
        print(f"S_c = {sc}: g_c sin(theta - theta_c) per seed x offset:\n"
              f"{np.round([f.value * s for f, s in zip(found, sin_off, strict=True)], 4)}"
              f" ({seconds:.0f} s)", flush=True)
        out[f"search_seconds_{sc:g}"] = seconds


def _main(argv=None) -> int:
    args = parse(argv)
    reporting.RESULTS.force = args.force
    files = [os.path.join(ROOT, "figures", f"wet_bidisperse.{ext}") for ext in ("png", "json")]
    if args.replot:
        replot(files)
        return 0
    reporting.RESULTS.check(files)
    out = protocol(args)
    piles, angles = prepare(out)
    search(out, piles, angles)
    summarize(out)
    plot(out)
    reporting.RESULTS.write_json(files[1], out)
    return 0


def summarize(out) -> None:
    """Per configuration and S_c: the fitted constant C of g_c = C / sin(theta - theta_c)
    (geometric mean of g_c sin(theta - theta_c)), the spread of the points around that line,
    and the ratio C(S_c = 0.1) / C(S_c = 0.01)."""
    fits = []
    for conf in out["configurations"]:
        row = {"seed": conf["seed"]}
        for sc in RUPTURE_SEPARATIONS:
            pts = [p for p in out["points"]
                   if p["seed"] == conf["seed"] and p["rupture_separation"] == sc]
            c = np.array([p["g_c"] * p["sin_reduced"] for p in pts])
            row[f"C_{sc:g}"] = float(np.exp(np.mean(np.log(c))))
            row[f"max_deviation_from_line_{sc:g}"] = float(np.max(np.abs(c / row[f"C_{sc:g}"]
                                                                         - 1)))
            # free power law g_c ~ sin(theta - theta_c)**-k (eq. 2.8: k = 1)
            x = np.log([p["sin_reduced"] for p in pts])
            y = np.log([p["g_c"] for p in pts])
            row[f"exponent_{sc:g}"] = float(-np.polyfit(x, y, 1)[0])
            # the same fit without the tilt closest to theta_c, where an error of theta_c
            # weighs most on sin(theta - theta_c): how much the exponent owes to that point
            far = x > x.min()
            row[f"exponent_{sc:g}_without_closest"] = (
                float(-np.polyfit(x[far], y[far], 1)[0]) if far.sum() >= 2 else None)
        row["stability_ratio"] = row["C_0.1"] / row["C_0.01"]
        fits.append(row)
    out["fits"] = fits
    ratios = [f["stability_ratio"] for f in fits]
    out["stability_ratio_min"] = float(np.min(ratios))
    out["stability_ratio_median"] = float(np.median(ratios))
    for sc in RUPTURE_SEPARATIONS:
        k = [f[f"exponent_{sc:g}"] for f in fits]
        out[f"exponent_range_{sc:g}"] = [float(np.min(k)), float(np.max(k))]
        far = [f[f"exponent_{sc:g}_without_closest"] for f in fits]
        if None not in far and len(far) > 1:
            out[f"exponent_mean_{sc:g}_without_closest"] = [
                float(np.mean(far)), float(np.std(far, ddof=1) / np.sqrt(len(far)))]
        print(f"S_c = {sc:g}: fitted exponents k of g_c ~ sin^-k: {np.round(k, 2)}")
    print("C(S_c=0.1)/C(S_c=0.01) per seed:", np.round(ratios, 2), flush=True)


def plot(out) -> None:
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = plt.subplots(2, 1, figsize=(5, 7), sharex=True)
    for ax, sc in zip(axes, RUPTURE_SEPARATIONS, strict=True):
        for conf, fit in zip(out["configurations"], out["fits"], strict=True):
            pts = [p for p in out["points"]
                   if p["seed"] == conf["seed"] and p["rupture_separation"] == sc]
            x = np.array([p["sin_reduced"] for p in pts])
            color = colors[conf["seed"] % len(colors)]
            ax.errorbar(x, [p["g_c"] for p in pts],
                        yerr=[[p["g_c"] - p["g_low"] for p in pts],
                              [p["g_high"] - p["g_c"] for p in pts]], fmt="o", color=color,
                        label=f"theta_c = {conf['theta_c_deg']:.1f} deg")
            xs = np.geomspace(x.min(), x.max(), 20)
            ax.plot(xs, fit[f"C_{sc:g}"] / xs, color=color, lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylabel("g_c")
        ax.set_title(f"S_c = {sc:g}: lines g_c = C / sin(theta - theta_c) (eq. 2.8)",
                     fontsize=9)
        ax.legend(fontsize=6)
    axes[1].set_xlabel("sin(theta - theta_c)")
    fig.suptitle(f"Fig. 2.15, wet bidisperse piles, N = {out['n']} ({out['setting']})",
                 fontsize=10)
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, os.path.join(ROOT, "figures", "wet_bidisperse.png"),
                                  dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    return reporting.exit_code(lambda: _main(argv), "wet_bidisperse.py")


if __name__ == "__main__":
    sys.exit(main())
