"""Gradients of yield thresholds with respect to the rupture separation S_c (Figs. 2.12, 2.15),
by implicit differentiation through the run, validated against finite differences of bisection
thresholds.

    python experiments/threshold_gradients.py          # quick: 2-layer regular pile, N=60 pile
    python experiments/threshold_gradients.py --full   # 3-layer regular pile, N=200 pile

For each pile the threshold g_c(S_c) is found twice at S_c = 0.05:
- by safeguarded Newton on the smooth runaway criterion D(g, S_c) = 0.5 (``gradient_threshold``:
  ``jax.grad`` through the whole run), which also returns dg_c/dS_c = -(dD/dS_c)/(dD/dg);
- by batched bisection at S_c = 0.025, 0.05, 0.075 (one program), whose central difference is
  the reference; its uncertainty follows from the final bracket widths.
Expected (thesis): ~0 for a regular pile (Fig. 2.12, force balance only), > 0 for a wet
bidisperse pile (Fig. 2.15, larger S_c more stable).
Setting: the smoothed minimal bridge (w = 1e-3) and contacts whose stiffness stays finite at
onset, because gradients through the plain alpha = 0.5 spring diverge there (dF/d delta -> inf):
Hertz for the regular pile, the alpha = 0.5 spring with a linear start below delta = 1e-6
(``nonlinear_spring_smooth``) for the bidisperse pile; quasi-static loading (settle 5 untilted
with b = 0.5 and gravity raised in 10 steps, tilt ramped over 2) and b = 0.5 during the hold, so
that the run is contracting and its tangent dynamics stays bounded (an undamped disordered pile
jiggles chaotically and its gradients are noise). The bidisperse pile (Table 2.1 preparation,
seed 0) creeps under load instead of failing at once, so its criterion is D(t_end) = 0.2.
Writes figures/threshold_gradients.json and figures/threshold_gradients.png.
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
from wetjax import protocols, scenes, theory, yielding  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUPTURE = 0.05
STEP = 0.025
LOADING = yielding.Loading(settle_time=5.0, ramp_time=2.0, ramp_stages=10, settle_drag=0.5,
                           settle_ramp_stages=10)


def cases(full: bool):
    """(label, particles, scene, tilt, bracket, spacing, regular?) per pile."""
    layers = 3 if full else 2
    particles, channel = scenes.regular_pile(layers)
    scene = wj.Scene(channel, repulsion="hertz", bridges="minimal_smooth", drag=True,
                     body_forces="gravity")
    tilt = math.radians(70.0)
    theta_c = theory.critical_angle(0.5, 0.125)
    g = theory.critical_gravity(layers, tilt, theta_c, math.pi / 4)
    yield (f"isostatic regular pile, {layers} layers, theta = 70 deg", particles, scene, tilt,
           (0.7 * g, 1.3 * g), "linear", {"g_c_theory": g, "runaway": 0.5})

    n = 300 if full else 200
    times = (67.0, 133.0, 200.0) if full else (5.0, 35.0, 50.0)
    pile = protocols.sedimented_pile(n, seed=0, times=times)
    tilt = math.radians(20.0)
    scene = wj.Scene(pile[1], repulsion="nonlinear_spring_smooth", bridges="minimal_smooth",
                     drag=True, body_forces="gravity")
    # a damped disordered pile creeps rather than failing at once: its downhill displacement
    # grows smoothly with g and falls with S_c, so the criterion is D(t_end) = 0.2
    yield (f"wet bidisperse pile, N = {n}, L = 18, theta = 20 deg", pile[0], scene, tilt,
           (0.1, 1.0), "geometric", {"runaway": 0.2})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--replot", action="store_true", help="redraw from the existing JSON")
    args = ap.parse_args(argv)
    if args.replot:
        with open(os.path.join(ROOT, "figures", "threshold_gradients.json")) as f:
            plot(json.load(f))
        return 0
    t_end = 8.0 if args.full else 5.0
    out = {"setting": "full" if args.full else "quick", "t_end": t_end,
           "rupture_separation": RUPTURE, "finite_difference_step": STEP,
           "loading": LOADING._asdict(), "hold_drag": 0.5, "rupture_width": 1e-3,
           "command": "python experiments/threshold_gradients.py"
           + (" --full" if args.full else ""), "cases": []}
    for label, particles, scene, tilt, bracket, spacing, extra in cases(args.full):
        params = wj.Params(dt=5e-4, drag=0.5, tilt=tilt, rupture_separation=RUPTURE,
                           rupture_width=1e-3, gravity=bracket[0])
        scs = np.array([RUPTURE - STEP, RUPTURE, RUPTURE + STEP])
        t0 = time.perf_counter()
        bis = yielding.bisect_thresholds(
            scene, particles, params.replace(rupture_separation=scs, tilt=np.full(3, tilt),
                                             gravity=np.zeros(3)),
            "gravity", bracket[0], bracket[1], t_end=t_end, tolerance=0.01, points=3,
            loading=LOADING, spacing=spacing, runaway=extra["runaway"])
        bis_seconds = time.perf_counter() - t0
        g_minus, g_mid, g_plus = (b.value for b in bis)
        fd = (g_plus - g_minus) / (2 * STEP)
        fd_err = 0.5 * ((bis[2].high - bis[2].low) + (bis[0].high - bis[0].low)) / (2 * STEP)
        t0 = time.perf_counter()
        # the same information as the bisection: the initial bracket, its (geometric) centre
        guess = 0.5 * sum(bracket) if spacing == "linear" else math.sqrt(bracket[0] * bracket[1])
        grad = yielding.gradient_threshold(
            scene, particles, params, "gravity", guess, t_end=t_end, tolerance=0.01,
            bracket=bracket, runaway=extra["runaway"],
            sensitivity_to=("rupture_separation",), loading=LOADING)
        grad_seconds = time.perf_counter() - t0
        derivative = grad.sensitivities["rupture_separation"]
        row = {"case": label, "tilt_deg": math.degrees(tilt), **extra,
               "bisection": {"rupture_separations": scs.tolist(),
                             "g_c": [b.value for b in bis],
                             "brackets": [[b.low, b.high] for b in bis],
                             "runs": [b.runs for b in bis], "seconds": bis_seconds},
               "finite_difference_dg_dSc": fd, "finite_difference_uncertainty": fd_err,
               "gradient": {"g_c": grad.value, "dg_dSc": derivative, "runs": grad.runs,
                            "history": grad.history, "seconds": grad_seconds},
               "relative_dg_dSc_gradient": derivative / grad.value,
               "relative_dg_dSc_fd": fd / g_mid,
               # the tangent dynamics of a plastic, creeping pile can diverge (chaos): then
               # dD/dg and dD/dS_c are overflow-sized noise and their ratio means nothing
               "tangent_max": max(abs(h[2]) for h in grad.history),
               "gradient_valid": bool(max(abs(h[2]) for h in grad.history) < 1e8),
               "agree": bool(abs(derivative - fd) <= 2 * fd_err + 0.1 * abs(fd))}
        out["cases"].append(row)
        print(f"{label}: bisection g_c(S_c) = {np.round([b.value for b in bis], 4)} "
              f"({sum(b.runs for b in bis)} runs), FD dg/dS_c = {fd:.3f} +- {fd_err:.3f}; "
              f"Newton g_c = {grad.value:.4f} ({grad.runs} forward+reverse runs), "
              f"dg/dS_c = {derivative:.3f}", flush=True)
    plot(out)
    with open(os.path.join(ROOT, "figures", "threshold_gradients.json"), "w") as f:
        json.dump(out, f, indent=1)
    return 0


def plot(out) -> None:
    fig, axes = plt.subplots(1, len(out["cases"]), figsize=(4.2 * len(out["cases"]), 3.6),
                             squeeze=False)
    for ax, case in zip(axes[0], out["cases"], strict=True):
        b = case["bisection"]
        sc = np.array(b["rupture_separations"])
        g = np.array(b["g_c"])
        br = np.array(b["brackets"])
        ax.errorbar(sc, g, yerr=[g - br[:, 0], br[:, 1] - g], fmt="o",
                    label="bisection thresholds")
        g0 = case["gradient"]["g_c"]
        slope = case["gradient"]["dg_dSc"]
        xs = np.linspace(sc.min(), sc.max(), 3)
        valid = case.get("gradient_valid", True)
        ax.plot(xs, g0 + slope * (xs - out["rupture_separation"]), "-" if valid else ":",
                label=f"Newton threshold + gradient ({slope:.2f})"
                + ("" if valid else f"; tangent diverged ({case['tangent_max']:.0e}): invalid"))
        fd = case["finite_difference_dg_dSc"]
        ax.plot(xs, g0 + fd * (xs - out["rupture_separation"]), "--", color="gray",
                label=f"finite differences of bisection ({fd:.2f})")
        ax.set_xlabel("S_c")
        ax.set_ylabel("g_c")
        ax.set_title(case["case"], fontsize=8)
        ax.legend(fontsize=6)
    fig.suptitle(f"dg_c/dS_c: implicit gradient vs bisection ({out['setting']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(os.path.join(ROOT, "figures", "threshold_gradients.png"), dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
