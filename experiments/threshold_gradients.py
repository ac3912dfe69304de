"""Gradients of yield thresholds with respect to the rupture separation S_c (Figs. 2.12, 2.15),
validated against finite differences of bisection thresholds.

    python experiments/threshold_gradients.py          # quick: 2-layer regular pile, N=200 x 5
    python experiments/threshold_gradients.py --full   # 3-layer regular pile, N=300 piles x 9

Regular pile (dynamic, smooth relaxation): g_c(S_c) at S_c = 0.05 by safeguarded Newton on the
smooth runaway criterion D(g, S_c) = 0.5 (``yielding.gradient_threshold``: ``jax.grad`` through
the whole run, Hertz contacts, smoothed bridge w = 1e-3, quasi-static loading, b = 0.5 hold),
which also returns dg_c/dS_c = -(dD/dS_c)/(dD/dg); reference: batched bisection at S_c = 0.025,
0.05 +- (0.005, 0.01, 0.025) to 2e-5 relative, central differences at each step (error bar: the
brackets' half widths over 2h) and their Richardson extrapolation from h = 0.005 and 0.01 (g_c(S_c)
is curved: the slopes left and right of 0.05 differ by ~0.1 over 0.025), ~0.002, so 0 and 0.1 are
told apart. Thesis: ~0 (Fig. 2.12).

Regular pile (quasi-static, the thesis's laws: sharp minimal bridge, alpha = 0.5 spring): the
end of the equilibrium branch under slowly raised g on a grid of S_c (bisection to 1e-6), its
mechanism (fold: dg_c/dS_c = 0 exactly; rupture: 1/(ds_k/dg)) and the central difference at
S_c = 0.05 with h = 0.01.

Wet bidisperse pile (quasi-static, ``wetjax.statics``): reverse mode through the dynamics of a
creeping disordered pile is chaotic (its tangent diverged to ~1e118 in session 2), so here the
threshold is the end of the athermal quasi-static equilibrium branch under slowly raised g at
theta = 20 deg (exact minimal bridge, alpha = 0.5 spring with a linear start below 1e-6).
Each S_c of a grid gets its threshold (bisection to 1 %, then Newton on s_k(x*(g)) = S_c for
the critical bridge k) and the implicit derivative dg_c/dS_c = 1/(ds_k/dg) (0 where the branch
ends in a fold). Validation: central differences (h = 5e-4) of thresholds at the rupture-type
points, and the count of minimisations against a bisection to 1e-6. Thesis: larger S_c more
stable (Fig. 2.15); the grid's least-squares slope is the macroscopic dg_c/dS_c. Over the
seeds: the seed average of the implicit derivatives (over seeds and grid) against the slope of
the seed-averaged g_c(S_c), each with the standard error over seeds (the finite-difference checks
and the bisection-only count are made on the first seed).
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
import reporting  # noqa: E402

import wetjax as wj  # noqa: E402

wj.enable_float64()
from wetjax import configurations as scenes  # noqa: E402
from wetjax import protocols, statics, theory, yielding  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUPTURE = 0.05
QS_STEP = 5e-4  # finite-difference step of the quasi-static thresholds
TIGHT = 2e-5  # relative bracket of the dynamic bisection: FD error ~0.002 at h = 0.005
FD_STEPS = (0.005, 0.01, 0.025)  # central-difference steps of the dynamic thresholds
NEWTON_TOLERANCE = 2e-3
CASE_OF_METHOD = {"dynamic": "dynamic", "quasi-static regular": "quasistatic_regular",
                  "quasi-static": "bidisperse"}
QS_REGULAR_STEP = 0.01  # FD step of the regular pile's quasi-static thresholds
QS_REGULAR_GRID = (0.001, 0.002, 0.005, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.075, 0.1)
LOADING = yielding.Loading(settle_time=5.0, ramp_time=2.0, ramp_stages=10, settle_drag=0.5,
                           settle_ramp_stages=10)


def regular_case(full: bool):
    """(label, particles, scene, tilt, bracket, theory g_c) of the regular pile."""
    layers = 3 if full else 2
    particles, channel = scenes.regular_pile(layers)
    scene = wj.Scene(channel, repulsion="hertz", bridges="minimal_smooth", drag=True,
                     body_forces="gravity")
    tilt = math.radians(70.0)
    theta_c = theory.critical_angle(0.5, 0.125)
    g = theory.critical_gravity(layers, tilt, theta_c, math.pi / 4)
    return (f"isostatic regular pile, {layers} layers, theta = 70 deg", particles, scene, tilt,
            (0.7 * g, 1.3 * g), g)


def dynamic_regular(full: bool, t_end: float) -> dict:
    label, particles, scene, tilt, bracket, g_theory = regular_case(full)
    params = wj.Params(dt=5e-4, drag=0.5, tilt=tilt, rupture_separation=RUPTURE,
                       rupture_width=1e-3, gravity=bracket[0])
    scs = RUPTURE + np.array([-s for s in FD_STEPS[::-1]] + [0.0] + list(FD_STEPS))
    t0 = time.perf_counter()
    bis = yielding.bisect_thresholds(
        scene, particles, params.replace(rupture_separation=scs, tilt=np.full(scs.size, tilt),
                                         gravity=np.zeros(scs.size)),
        "gravity", bracket[0], bracket[1], t_end=t_end, tolerance=TIGHT, points=3,
        loading=LOADING, runaway=0.5)
    bis_seconds = time.perf_counter() - t0
    by_sc = dict(zip(np.round(scs, 6), bis, strict=True))
    differences = []
    for h in FD_STEPS:
        lo, hi = by_sc[round(RUPTURE - h, 6)], by_sc[round(RUPTURE + h, 6)]
        differences.append({"step": h, "dg_dSc": (hi.value - lo.value) / (2 * h),
                            "uncertainty": 0.5 * ((hi.high - hi.low) + (lo.high - lo.low))
                            / (2 * h)})
    # Richardson: D(h) = D0 + c h^2 from the two smallest steps (h and 2h)
    small, double = differences[0], differences[1]
    assert abs(double["step"] - 2 * small["step"]) < 1e-12
    fd = (4 * small["dg_dSc"] - double["dg_dSc"]) / 3
    fd_err = math.hypot(4 * small["uncertainty"], double["uncertainty"]) / 3
    t0 = time.perf_counter()
    grad = yielding.gradient_threshold(
        scene, particles, params, "gravity", 0.5 * sum(bracket), t_end=t_end,
        tolerance=NEWTON_TOLERANCE, bracket=bracket, runaway=0.5,
        sensitivity_to=("rupture_separation",), loading=LOADING)
    derivative = grad.sensitivities["rupture_separation"]
    row = {"case": label, "method": "dynamic", "tilt_deg": math.degrees(tilt),
           "g_c_theory": g_theory, "runaway": 0.5,
           "bisection": {"rupture_separations": scs.tolist(), "g_c": [b.value for b in bis],
                         "brackets": [[b.low, b.high] for b in bis],
                         "runs": [b.runs for b in bis], "seconds": bis_seconds},
           "central_differences": differences,
           "finite_difference_dg_dSc": fd, "finite_difference_uncertainty": fd_err,
           "finite_difference_method": f"Richardson from h = {small['step']:g} and "
                                       f"{double['step']:g}",
           "gradient": {"g_c": grad.value, "dg_dSc": derivative, "runs": grad.runs,
                        "tolerance": NEWTON_TOLERANCE, "history": grad.history,
                        "seconds": time.perf_counter() - t0},
           "tangent_max": max(abs(h[2]) for h in grad.history),
           "bisection_tolerance": TIGHT,
           # the error bar tells 0 from 0.1 when 0.1 is at least four of them
           "discriminates_0_from_0.1": bool(fd_err <= 0.025),
           "finite_difference_nonzero": bool(abs(fd) > 2 * fd_err),
           "agree": bool(abs(derivative - fd) <= 2 * fd_err + 0.1 * abs(fd))}
    print(f"{label}: bisection g_c(S_c) = {np.round([b.value for b in bis], 5)} "
          f"({sum(b.runs for b in bis)} runs); central differences "
          + ", ".join(f"h = {d['step']:g}: {d['dg_dSc']:.3f} +- {d['uncertainty']:.3f}"
                      for d in differences)
          + f"; Richardson {fd:.3f} +- {fd_err:.3f}; Newton g_c = {grad.value:.5f} "
          f"({grad.runs} forward+reverse runs), dg/dS_c = {derivative:.3f}", flush=True)
    return row


def quasistatic_regular(full: bool) -> dict:
    """The regular pile's quasi-static threshold over a grid of S_c, with the thesis's laws."""
    layers = 3 if full else 2
    particles, channel = scenes.regular_pile(layers)
    scene = wj.Scene(channel, repulsion="nonlinear_spring_smooth", bridges="minimal",
                     body_forces="gravity")
    tilt = math.radians(70.0)
    g_theory = theory.critical_gravity(layers, tilt, theory.critical_angle(0.5, 0.125),
                                       math.pi / 4)

    def threshold(sc):
        return statics.quasistatic_threshold(
            scene, particles, wj.Params(tilt=tilt, rupture_separation=float(sc)),
            start=0.3 * g_theory, growth=1.1, tolerance=1e-6)

    t0 = time.perf_counter()
    points = []
    for sc in QS_REGULAR_GRID:
        r = threshold(sc)
        points.append({"S_c": sc, "g_c": r.value, "bracket": [r.low, r.high],
                       "mechanism": r.mechanism, "critical_pair": r.critical_pair,
                       "dg_dSc": r.dload_dSc,
                       "minimisations": r.minimisations + r.newton_minimisations})
        print(f"  regular quasi-static S_c = {sc:g}: g_c = {r.value:.7f} ({r.mechanism}), "
              f"dg/dS_c = {r.dload_dSc:.4g}", flush=True)
    lo, mid, hi = (threshold(RUPTURE + d) for d in (-QS_REGULAR_STEP, 0.0, QS_REGULAR_STEP))
    fd = (hi.value - lo.value) / (2 * QS_REGULAR_STEP)
    fd_err = 0.5 * ((hi.high - hi.low) + (lo.high - lo.low)) / (2 * QS_REGULAR_STEP)
    print(f"  regular quasi-static FD at S_c = {RUPTURE}: {fd:.3g} +- {fd_err:.2g} "
          f"(implicit {mid.dload_dSc:.3g}, {mid.mechanism})", flush=True)
    return {"case": f"isostatic regular pile, {layers} layers, theta = 70 deg",
            "method": "quasi-static regular", "tilt_deg": 70.0, "g_c_theory": g_theory,
            "laws": "nonlinear_spring_smooth (alpha = 0.5), minimal (sharp)",
            "bisection_tolerance": 1e-6, "points": points,
            "finite_difference": {"S_c": RUPTURE, "step": QS_REGULAR_STEP, "dg_dSc": fd,
                                  "uncertainty": fd_err, "implicit": mid.dload_dSc,
                                  "mechanism": mid.mechanism, "g_c": mid.value,
                                  "bracket": [mid.low, mid.high]},
            "deviation_from_theory": mid.value / g_theory - 1,
            "discriminates_0_from_0.1": bool(fd_err <= 0.025),
            "seconds": time.perf_counter() - t0}


def quasistatic_bidisperse(full: bool) -> dict:
    n = 300 if full else 200
    seeds = tuple(range(9)) if full else tuple(range(5))
    grid = np.round(np.linspace(0.01, 0.1, 19 if full else 10), 4)
    times = (67.0, 133.0, 200.0) if full else (5.0, 35.0, 50.0)
    tilt = math.radians(20.0)
    row = {"case": f"wet bidisperse pile, N = {n}, L = 18, theta = 20 deg", "method":
           "quasi-static", "tilt_deg": 20.0, "n": n, "seeds": list(seeds),
           "preparation_times": times, "bracket_tolerance": 0.01, "fd_step": QS_STEP,
           "piles": []}
    for seed in seeds:
        particles, channel = protocols.sedimented_pile(n, seed=seed, times=times)
        scene = wj.Scene(channel, repulsion="nonlinear_spring_smooth", bridges="minimal",
                         body_forces="gravity")

        def threshold(sc, tolerance=0.01, locate_ruptures=True, scene=scene,
                      particles=particles):
            return statics.quasistatic_threshold(
                scene, particles, wj.Params(tilt=tilt, rupture_separation=float(sc)),
                start=0.05, growth=1.1, tolerance=tolerance, locate_ruptures=locate_ruptures)

        t0 = time.perf_counter()
        points = []
        for sc in grid:
            r = threshold(sc)
            point = {"S_c": float(sc), "g_c": r.value, "mechanism": r.mechanism,
                     "critical_pair": r.critical_pair, "dg_dSc": r.dload_dSc,
                     "bracket": [r.low, r.high],
                     "minimisations": r.minimisations + r.newton_minimisations}
            points.append(point)
            print(f"  seed {seed} S_c = {sc:.4f}: g_c = {r.value:.6f} ({r.mechanism}), "
                  f"dg/dS_c = {r.dload_dSc:.4g}", flush=True)
        checks = []
        ruptures = [p for p in points if p["mechanism"] == "rupture"]
        first = seed == seeds[0]  # the checks and the run count, on the first seed only
        for p in ruptures[:: max(1, len(ruptures) // 3)][:3] if first else ():
            # g_c(S_c) is piecewise: the difference is taken inside the piece (same critical
            # bridge on both sides), shrinking the step until it is
            for h in (QS_STEP, QS_STEP / 5, QS_STEP / 25):
                lo, hi = threshold(p["S_c"] - h), threshold(p["S_c"] + h)
                same = (lo.mechanism == hi.mechanism == "rupture"
                        and lo.critical_pair == hi.critical_pair == tuple(p["critical_pair"]))
                if same:
                    break
            fd = (hi.value - lo.value) / (2 * h)
            checks.append({"S_c": p["S_c"], "step": h, "implicit": p["dg_dSc"],
                           "finite_difference": fd, "same_critical_bridge": bool(same),
                           "relative_difference": abs(fd - p["dg_dSc"]) / abs(fd)})
            print(f"  check S_c = {p['S_c']:.4f} (h = {h:g}, same piece: {same}): implicit "
                  f"{p['dg_dSc']:.5g}, FD {fd:.5g}", flush=True)
        scs = np.array([p["S_c"] for p in points])
        gcs = np.array([p["g_c"] for p in points])
        slope = float(np.polyfit(scs, gcs, 1)[0])
        pile = {"seed": seed, "points": points, "fd_checks": checks,
                "least_squares_slope": slope,
                "mean_local_derivative": float(np.mean([p["dg_dSc"] for p in points]))}
        if first:
            # run count: the same threshold by bisection alone (no rupture location), to 1e-6
            mid = (ruptures or points)[0]
            tight = threshold(mid["S_c"], tolerance=1e-6, locate_ruptures=False)
            pile["bisection_only"] = {"S_c": mid["S_c"], "g_c": tight.bisection_value,
                                      "minimisations": tight.minimisations,
                                      "newton_value": tight.value}
            pile["newton"] = {"S_c": mid["S_c"], "g_c": mid["g_c"],
                              "minimisations": mid["minimisations"]}
        pile["seconds"] = time.perf_counter() - t0
        row["piles"].append(pile)
        print(f"  seed {seed}: slope of g_c(S_c) {slope:.3f}, mean local derivative "
              f"{pile['mean_local_derivative']:.3f}", flush=True)
    row["seed_average"] = seed_average(row["piles"])
    return row


def seed_average(piles: list[dict]) -> dict:
    """The seed-averaged g_c(S_c), its slope, and the seed average of the implicit derivatives,
    each with its standard error over the seeds (the slope of the mean is the mean of the
    per-seed slopes, since a least-squares slope is linear in the data)."""
    scs = np.array([p["S_c"] for p in piles[0]["points"]])
    g = np.array([[p["g_c"] for p in pile["points"]] for pile in piles])
    slopes = np.array([pile["least_squares_slope"] for pile in piles])
    local = np.array([pile["mean_local_derivative"] for pile in piles])
    n = len(piles)

    def sem(v):
        return float(np.std(v, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")

    folds = sum(p["mechanism"] == "fold" for pile in piles for p in pile["points"])
    out = {"seeds": n, "S_c": scs.tolist(), "mean_g_c": g.mean(axis=0).tolist(),
           "sem_g_c": (g.std(axis=0, ddof=1) / math.sqrt(n)).tolist() if n > 1 else None,
           "slope_of_mean": float(np.polyfit(scs, g.mean(axis=0), 1)[0]),
           "slope_sem": sem(slopes), "mean_implicit": float(local.mean()),
           "implicit_sem": sem(local), "folds": int(folds), "thresholds": int(g.size)}
    difference = out["slope_of_mean"] - out["mean_implicit"]
    out["difference"] = difference
    out["difference_sem"] = math.hypot(out["slope_sem"], out["implicit_sem"])
    return out


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    reporting.add_force(ap)
    ap.add_argument("--replot", action="store_true", help="redraw from the existing JSON")
    ap.add_argument("--cases", default="", help="comma-separated cases to rerun (dynamic, "
                    "quasistatic_regular, bidisperse); the others are kept from the existing "
                    "JSON (needs --force)")
    args = ap.parse_args(argv)
    reporting.RESULTS.force = args.force
    files = [os.path.join(ROOT, "figures", f"threshold_gradients.{ext}") for ext in ("png", "json")]
    if args.replot:
        reporting.RESULTS.regenerate(files[0])
        with open(files[1]) as f:
            plot(json.load(f))
        return 0
    reporting.RESULTS.check(files)
    start = time.perf_counter()
    t_end = 8.0 if args.full else 5.0
    out = {"setting": "full" if args.full else "quick", "t_end": t_end,
           "rupture_separation": RUPTURE, "finite_difference_steps": FD_STEPS,
           "loading": LOADING._asdict(), "hold_drag": 0.5, "rupture_width": 1e-3,
           "command": "python experiments/threshold_gradients.py"
           + (" --full" if args.full else ""),
           "cases": []}
    runs = {"dynamic": lambda: dynamic_regular(args.full, t_end),
            "quasistatic_regular": lambda: quasistatic_regular(args.full),
            "bidisperse": lambda: quasistatic_bidisperse(args.full)}
    chosen = args.cases.split(",") if args.cases else list(runs)
    unknown = sorted(set(chosen) - set(runs))
    if unknown:
        raise SystemExit(f"threshold_gradients.py: error: unknown case(s) {unknown}; choose "
                         f"from {sorted(runs)}")
    kept = {}
    if args.cases:  # the other cases come from the existing JSON (same setting)
        with open(files[1]) as f:
            earlier = json.load(f)
        if earlier["setting"] != out["setting"]:
            raise SystemExit("threshold_gradients.py: error: --cases keeps the other cases of "
                             f"figures/threshold_gradients.json, which is a {earlier['setting']}"
                             " run")
        kept = {CASE_OF_METHOD[c["method"]]: c for c in earlier["cases"]}
        out["rerun"] = {"cases": chosen, "earlier_seconds": earlier.get("seconds")}
    for key, make in runs.items():
        if key in chosen:
            case = make()
        elif key in kept:
            case = kept[key]
        else:
            raise SystemExit(f"threshold_gradients.py: error: no earlier result for case "
                             f"{key!r}: run it too")
        out["cases"].append(case)
    out["seconds"] = time.perf_counter() - start
    plot(out)
    reporting.RESULTS.write_json(files[1], out)
    return 0


def plot(out) -> None:
    fig, axes = plt.subplots(1, len(out["cases"]), figsize=(4.6 * len(out["cases"]), 3.8),
                             squeeze=False)
    for ax, case in zip(axes[0], out["cases"], strict=True):
        if case.get("method") == "quasi-static":
            for pile in case["piles"]:
                sc = np.array([p["S_c"] for p in pile["points"]])
                g = np.array([p["g_c"] for p in pile["points"]])
                line, = ax.plot(sc, g, "o", ms=4, label=f"seed {pile['seed']}: quasi-static g_c")
                half = 0.25 * (sc[1] - sc[0])
                for p in pile["points"]:
                    ls = "-" if p["mechanism"] == "rupture" else ":"
                    ax.plot([p["S_c"] - half, p["S_c"] + half],
                            [p["g_c"] - half * p["dg_dSc"], p["g_c"] + half * p["dg_dSc"]],
                            ls, color="k", lw=1)
                for c in pile["fd_checks"]:
                    ax.annotate(f"FD {c['finite_difference']:.3g}\nimpl. {c['implicit']:.3g}",
                                (c["S_c"], np.interp(c["S_c"], sc, g)), fontsize=5,
                                xytext=(3, -14), textcoords="offset points")
                xs = np.array([sc.min(), sc.max()])
                ax.plot(xs, np.polyval(np.polyfit(sc, g, 1), xs), "--", color=line.get_color(),
                        lw=0.8, label=f"slope {pile['least_squares_slope']:.2f}")
            ax.plot([], [], "-", color="k", label="implicit dg_c/dS_c (rupture)")
            ax.plot([], [], ":", color="k", label="fold: dg_c/dS_c = 0")
            avg = case.get("seed_average")
            if avg and avg["seeds"] > 1:
                ax.errorbar(avg["S_c"], avg["mean_g_c"], yerr=avg["sem_g_c"], fmt="s-",
                            color="k", ms=4, lw=1.5,
                            label=f"mean of {avg['seeds']} seeds: slope "
                                  f"{avg['slope_of_mean']:.2f} +- {avg['slope_sem']:.2f}; "
                                  f"mean implicit {avg['mean_implicit']:.2f} +- "
                                  f"{avg['implicit_sem']:.2f}")
        elif case.get("method") == "quasi-static regular":
            sc = np.array([p["S_c"] for p in case["points"]])
            g = np.array([p["g_c"] for p in case["points"]])
            fold = np.array([p["mechanism"] == "fold" for p in case["points"]])
            ax.semilogx(sc[fold], g[fold], "o", label="fold (dg_c/dS_c = 0)")
            ax.semilogx(sc[~fold], g[~fold], "^", label="rupture-triggered")
            ax.axhline(case["g_c_theory"], color="gray", ls="--", lw=0.8, label="eq. 2.7")
            fd = case["finite_difference"]
            ax.plot([], [], " ", label=f"FD at S_c = {fd['S_c']:g}: {fd['dg_dSc']:.1e} +- "
                                       f"{fd['uncertainty']:.1e}")
        else:
            b = case["bisection"]
            sc = np.array(b["rupture_separations"])
            g = np.array(b["g_c"])
            br = np.array(b["brackets"])
            ax.errorbar(sc, g, yerr=[g - br[:, 0], br[:, 1] - g], fmt="o",
                        label="bisection thresholds")
            g0 = case["gradient"]["g_c"]
            slope = case["gradient"]["dg_dSc"]
            xs = np.linspace(sc.min(), sc.max(), 3)
            ax.plot(xs, g0 + slope * (xs - out["rupture_separation"]), "-",
                    label=f"Newton threshold + gradient ({slope:.2f})")
            fd = case["finite_difference_dg_dSc"]
            ax.plot(xs, g0 + fd * (xs - out["rupture_separation"]), "--", color="gray",
                    label=f"finite differences of bisection ({fd:.2f})")
        ax.set_xlabel("S_c")
        ax.set_ylabel("g_c")
        ax.set_title(case["case"] + f" ({case.get('method', 'dynamic')})", fontsize=8)
        ax.legend(fontsize=6)
    fig.suptitle(f"dg_c/dS_c: implicit gradients vs finite differences ({out['setting']})",
                 fontsize=10)
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, os.path.join(ROOT, "figures", "threshold_gradients.png"),
                                  dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    return reporting.exit_code(lambda: _main(argv), "threshold_gradients.py")


if __name__ == "__main__":
    sys.exit(main())
