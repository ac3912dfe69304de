"""S_c of a wet bidisperse pile recovered from its g_c(theta) curve (issue: calibration with
optax), through the quasi-static thresholds and their implicit derivatives.

    python experiments/calibrate_rupture.py          # quick: N = 200, one seed, 5 tilts
    python experiments/calibrate_rupture.py --full   # N = 300 (Table 2.1 times), 3 seeds

The synthetic data: the pile's quasi-static yield thresholds in gravity
(``statics.quasistatic_threshold``: sharp minimal bridges f_LB = 1, alpha = 0.5 spring) at the
tilts 20, 25, ..., 40 deg with the true S_c = 0.01. The calibration
(``calibration.fit_thresholds`` on ``calibration.quasistatic_thresholds``) starts from several
S_c and fits log S_c by relative least squares; the step is the Gauss-Newton optax
transformation fed the Jacobian of dg_c/dS_c (1/(ds_k/dg) where a bridge reaching S_c ends the
branch, 0 at a fold), chained with ``optax.clip`` (at most a factor e^0.3 per step) and
``optax.scale(-1)``. Context: g_c(S_c) of every tilt scanned around the truth, which shows the
pieces (one critical bridge each) and the jumps between them that the local derivative does
not see. Writes figures/calibrate_rupture.json and figures/calibrate_rupture.png.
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
import optax  # noqa: E402
import reporting  # noqa: E402

import wetjax as wj  # noqa: E402

wj.enable_float64()
from wetjax import calibration, protocols  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TRUTH = 0.01
TILTS_DEG = (20.0, 25.0, 30.0, 35.0, 40.0)
STARTS = (0.008, 0.0105, 0.013)
SCAN = (0.006, 0.008, 0.012, 0.014)  # besides the truth
THRESHOLD = dict(start=0.05, growth=1.1, tolerance=1e-3)
FIT_TOLERANCE = 2e-3  # relative residual per tilt; the folds' bisection is 1e-3


def _pile_case(n: int, seed: int, times) -> dict:
    particles, channel = protocols.sedimented_pile(n, seed=seed, times=times)
    scene = wj.Scene(channel, repulsion="nonlinear_spring_smooth", bridges="minimal",
                     body_forces="gravity")
    tilts = [math.radians(t) for t in TILTS_DEG]
    params = wj.Params(rupture_separation=TRUTH)
    t0 = time.perf_counter()
    truth = calibration.quasistatic_thresholds(scene, particles, params, tilts, **THRESHOLD)
    targets, slopes = truth({"rupture_separation": TRUTH})
    kinds = [r.mechanism for r in truth.results[0]]
    print(f"seed {seed}: targets {np.round(targets, 5)} ({kinds})", flush=True)
    scan = [{"S_c": TRUTH, "g_c": targets.tolist(), "dg_dSc": slopes["rupture_separation"]
              .tolist(), "mechanisms": kinds}]
    for sc in SCAN:
        g, d = truth({"rupture_separation": float(sc)})
        scan.append({"S_c": float(sc), "g_c": g.tolist(), "dg_dSc": d["rupture_separation"]
                     .tolist(), "mechanisms": [r.mechanism for r in truth.results[-1]]})
        print(f"  scan S_c = {sc:g}: g_c / target {np.round(g / targets, 4)}", flush=True)
    fits = []
    for s0 in STARTS:
        fn = calibration.quasistatic_thresholds(scene, particles, params, tilts, **THRESHOLD)
        optimizer = optax.chain(calibration.gauss_newton(), optax.clip(0.3), optax.scale(-1.0))
        # backtracking: a step across a jump of the piecewise g_c(S_c) that raises the loss
        # is halved from the best point (without it the start 0.008 cycled between pieces)
        res = calibration.fit_thresholds(fn, targets, {"rupture_separation": s0},
                                         optimizer=optimizer, tolerance=FIT_TOLERANCE,
                                         max_evaluations=8, backtrack=True)
        found = res.values["rupture_separation"]
        fits.append({"start": s0, "found": found, "relative_error": found / TRUTH - 1,
                     "converged": res.converged, "stopped": res.stopped,
                     "evaluations": res.evaluations, "loss": res.loss,
                     "residuals": res.residuals.tolist(),
                     "path": [h["values"]["rupture_separation"] for h in res.history],
                     "losses": [h["loss"] for h in res.history],
                     "mechanisms": [[r.mechanism for r in row] for row in fn.results]})
        print(f"  start {s0:g}: S_c = {found:.6g} ({res.stopped}, {res.evaluations} "
              f"evaluations, loss {res.loss:.2e})", flush=True)
    scan.sort(key=lambda row: row["S_c"])
    return {"seed": seed, "n": n, "targets": targets.tolist(),
            "target_mechanisms": kinds, "target_dg_dSc": slopes["rupture_separation"].tolist(),
            "scan": scan, "fits": fits, "seconds": time.perf_counter() - t0}


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    reporting.add_force(ap)
    ap.add_argument("--replot", action="store_true", help="redraw from the existing JSON")
    args = ap.parse_args(argv)
    reporting.RESULTS.force = args.force
    files = [os.path.join(ROOT, "figures", f"calibrate_rupture.{ext}") for ext in ("png", "json")]
    if args.replot:
        reporting.RESULTS.regenerate(files[0])
        with open(files[1]) as f:
            plot(json.load(f), files[0])
        return 0
    reporting.RESULTS.check(files)
    start = time.perf_counter()
    n, seeds = (300, (0, 1, 2)) if args.full else (200, (0,))
    times = (67.0, 133.0, 200.0) if args.full else (5.0, 35.0, 50.0)
    out = {"setting": "full" if args.full else "quick", "truth": TRUTH, "tilts_deg": TILTS_DEG,
           "starts": STARTS, "threshold": THRESHOLD, "fit_tolerance": FIT_TOLERANCE,
           "preparation_times": times,
           "optimizer": "gauss_newton + clip(0.3) + scale(-1), backtracking",
           "command": "python experiments/calibrate_rupture.py" + (" --full" if args.full
                                                                     else ""),
           "piles": [_pile_case(n, seed, times) for seed in seeds]}
    fits = [f for p in out["piles"] for f in p["fits"]]
    out["recovered"] = sum(f["converged"] for f in fits)
    out["fits"] = len(fits)
    out["seconds"] = time.perf_counter() - start
    plot(out, files[0])
    reporting.RESULTS.write_json(files[1], out)
    return 0


def plot(out: dict, path: str) -> None:
    piles = out["piles"]
    fig, axes = plt.subplots(len(piles), 2, figsize=(9, 3.6 * len(piles)), squeeze=False)
    for (left, right), pile in zip(axes, piles, strict=True):
        sc = np.array([row["S_c"] for row in pile["scan"]])
        g = np.array([row["g_c"] for row in pile["scan"]]) / np.array(pile["targets"])
        for k, tilt in enumerate(out["tilts_deg"]):
            left.plot(sc, g[:, k], "o-", ms=3, label=f"{tilt:g} deg "
                      f"({pile['target_mechanisms'][k]} at the truth)")
        left.axvline(out["truth"], color="gray", ls="--", lw=0.8)
        left.set_xlabel("S_c")
        left.set_ylabel("g_c / target")
        left.set_title(f"seed {pile['seed']}, N = {pile['n']}: quasi-static g_c(S_c)",
                       fontsize=9)
        left.legend(fontsize=6)
        for f in pile["fits"]:
            right.plot(range(1, len(f["path"]) + 1), f["path"], "o-", ms=3,
                       label=f"start {f['start']:g}: {f['found']:.5g} ({f['stopped']})")
        right.axhline(out["truth"], color="gray", ls="--", lw=0.8, label="true S_c")
        right.set_xlabel("evaluation")
        right.set_ylabel("S_c")
        right.set_title("Gauss-Newton (optax) from several starts", fontsize=9)
        right.legend(fontsize=6)
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    return reporting.exit_code(lambda: _main(argv), "calibrate_rupture.py")


if __name__ == "__main__":
    sys.exit(main())
