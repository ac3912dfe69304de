"""Fig. 2.14: critical angles of dry bidisperse piles, an ensemble over seeds as one batched
program per bisection step (seeds x bracket points).

    python experiments/critical_angles.py          # quick: N = 200, 300, 20 seeds, short protocol
    python experiments/critical_angles.py --full   # N = 200 and 300, 20 seeds, Table 2.1 times
    python experiments/critical_angles.py --seeds 4 --sizes 200   # a smoke run (~5 min)
    python experiments/critical_angles.py --observation 40,300,1000 --seeds 6 --sizes 200
        # the same quick piles on a tilt grid, watched for t = 40, 300 and 1000 in one run
    python experiments/critical_angles.py --com-path    # Fig. 2.13: the centre of mass's path

Protocol (section 2.4, Table 2.1): RSA of N bidisperse disks (ratio 1.4) in an L = 18 channel,
equilibration, sedimentation under g_sed = 0.3 with drag b = 0.5 on a flat bottom, disks touching
the bottom immobilized; then g = 0.15 tilted by theta with b = 0 as in the thesis (``--tilt-drag``
to change it). Yield = centre of mass runs away by more than half a diameter by t_end.
Deviation: t_end much shorter than the thesis's t > 1000 in the quick setting, and a shortened
sedimentation. Thesis: theta_c between 4.2 and 8.6 deg, median 5.8 deg.
Writes figures/critical_angles.png and figures/critical_angles.json.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import reporting  # noqa: E402

import wetjax  # noqa: E402
from wetjax import protocols, yielding  # noqa: E402

wetjax.enable_float64()

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    reporting.add_force(ap)
    ap.add_argument("--tilt-drag", type=float, default=0.0,
                    help="background drag during the tilt (thesis: 0)")
    ap.add_argument("--seeds", type=int, default=20, help="configurations per size (thesis 20)")
    ap.add_argument("--sizes", default="200,300", help="comma-separated numbers of disks")
    ap.add_argument("--tag", default="", help="suffix of the output files")
    ap.add_argument("--observation", default="",
                    help="comma-separated hold times: instead of the bisection, watch the piles "
                    "on a tilt grid and read the critical angle at each time "
                    "(figures/critical_angles_observation.*)")
    ap.add_argument("--grid", default="3.5,9.5,0.5", help="tilt grid low,high,step in degrees "
                    "for --observation")
    ap.add_argument("--com-path", action="store_true",
                    help="Fig. 2.13: the centre of mass through the preparation and the tilt "
                    "(figures/critical_angles_com_path.*)")
    ap.add_argument("--path-tilts", default="4,10", help="tilts (deg) for --com-path")
    args = ap.parse_args(argv)
    reporting.RESULTS.force = args.force
    if args.observation:
        return _observation(args)
    if args.com_path:
        return _com_path(args)
    files = [os.path.join(ROOT, "figures", f"critical_angles{args.tag}.{ext}")
             for ext in ("png", "json")]
    reporting.RESULTS.check(files)
    sizes, seeds = tuple(int(n) for n in args.sizes.split(",")), args.seeds
    if args.full:
        times, t_end, tol = (67.0, 133.0, 200.0), 300.0, 0.03
    else:
        times, t_end, tol = QUICK_TIMES, 40.0, 0.06
    out = {"setting": "full" if args.full else "quick", "t_end": t_end, "times": times,
           "tolerance_relative": tol, "gravity": 0.15, "sedimentation_gravity": 0.3,
           "seeds": seeds,
           "command": "python experiments/critical_angles.py" + (" --full" if args.full else "")
           + (f" --tilt-drag {args.tilt_drag:g}" if args.tilt_drag else "")
           + (f" --seeds {seeds}" if seeds != 20 else "")
           + (f" --sizes {args.sizes}" if args.sizes != "200,300" else "")
           + (f" --tag {args.tag}" if args.tag else ""),
           "tilt_drag": args.tilt_drag,
           "ensembles": {}}
    for n in sizes:
        t0 = time.perf_counter()
        piles = [protocols.sedimented_pile(n, seed=k, bridges=False, times=times)
                 for k in range(seeds)]
        prep = time.perf_counter() - t0
        t0 = time.perf_counter()
        found = yielding.critical_angles(piles, drag=args.tilt_drag, t_end=t_end, tolerance=tol)
        angles = [math.degrees(f.value) for f in found]
        out["ensembles"][str(n)] = {
            "critical_angles_deg": angles,
            "brackets_deg": [[math.degrees(f.low), math.degrees(f.high)] for f in found],
            "median_deg": float(np.median(angles)), "min_deg": float(np.min(angles)),
            "max_deg": float(np.max(angles)), "runs": int(sum(f.runs for f in found)),
            "preparation_seconds": prep, "search_seconds": time.perf_counter() - t0}
        print(f"N={n}: critical angles {np.round(angles, 2)} (median "
              f"{np.median(angles):.2f} deg; thesis 4.2-8.6, median 5.8)", flush=True)
    fig, ax = plt.subplots(figsize=(5, 4))
    for n, ens in out["ensembles"].items():
        a = np.sort(ens["critical_angles_deg"])
        ax.step(a, np.arange(1, len(a) + 1) / len(a), where="post", label=f"N = {n}")
    ax.axvspan(4.2, 8.6, color="gray", alpha=0.2, label="thesis range")
    ax.axvline(5.8, color="gray", ls="--", label="thesis median")
    ax.set_xlabel("critical angle (deg)")
    ax.set_ylabel("cumulative probability")
    ax.set_title(f"Fig. 2.14, dry bidisperse piles ({out['setting']})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, files[0], dpi=120)
    reporting.RESULTS.write_json(files[1], out)
    return 0


QUICK_TIMES = (5.0, 35.0, 50.0)  # the quick setting's preparation (Table 2.1 shortened)


def _observation(args) -> int:
    """Fig. 2.14's observation time as a suspect: the quick piles (same seeds, same
    preparation) tilted on a grid and watched once to the longest time; theta_c(t) per pile is
    the smallest grid tilt that has run away by t (bracket: the grid step below it)."""
    files = [os.path.join(ROOT, "figures", f"critical_angles_observation{args.tag}.{ext}")
             for ext in ("png", "json")]
    reporting.RESULTS.check(files)
    watch = sorted(float(t) for t in args.observation.split(","))
    low, high, step = (float(v) for v in args.grid.split(","))
    grid = np.arange(low, high + 0.5 * step, step)
    sizes, seeds = tuple(int(n) for n in args.sizes.split(",")), args.seeds
    out = {"setting": "quick piles", "times": QUICK_TIMES, "observation_times": watch,
           "grid_deg": grid.tolist(), "gravity": 0.15, "tilt_drag": args.tilt_drag,
           "seeds": seeds, "dt": 5e-4,
           "command": f"python experiments/critical_angles.py --observation {args.observation}"
           f" --seeds {seeds} --sizes {args.sizes} --grid {args.grid}"
           + (f" --tag {args.tag}" if args.tag else ""), "ensembles": {}}
    for n in sizes:
        t0 = time.perf_counter()
        piles = [protocols.sedimented_pile(n, seed=k, bridges=False, times=QUICK_TIMES)
                 for k in range(seeds)]
        scene = wetjax.Scene(yielding.common_channel(piles), drag=True, body_forces="gravity")
        tilts = np.tile(np.radians(grid), seeds)
        configs = [p for p, _ in piles for _ in grid]
        params = wetjax.Params(dt=5e-4, gravity=0.15, drag=args.tilt_drag, tilt=tilts)
        def reading(t, displacement, n=n, t0=t0):
            moved = (displacement > 0.5).reshape(seeds, grid.size)
            print(f"N={n}, t = {t:g} ({time.perf_counter() - t0:.0f} s): yielded per pile "
                  + " ".join("".join("x" if y else "." for y in row) for row in moved),
                  flush=True)

        seen = yielding.observed_yields(scene, configs, params, watch, on_reading=reading)
        ens = {"runs": len(configs), "seconds": time.perf_counter() - t0, "by_time": {}}
        for k, t in enumerate(watch):
            moved = seen.yielded[k].reshape(seeds, grid.size)
            # a pile that yields at one tilt and holds at a steeper one is reported as is
            brackets = yielding.grid_brackets(grid, moved)
            angles = [b.high for b in brackets]
            found = [a for a in angles if a is not None]
            ens["by_time"][f"{t:g}"] = {
                "critical_angles_deg": angles,
                "brackets_deg": [None if b.high is None else [b.low, b.high] for b in brackets],
                "median_deg": float(np.median(found)) if found else None,
                "not_monotonic": sum(not b.monotone for b in brackets),
                "yielded": moved.tolist()}
            print(f"N={n}, watched t = {t:g}: theta_c {angles} (median "
                  f"{ens['by_time'][f'{t:g}']['median_deg']})", flush=True)
        out["ensembles"][str(n)] = ens
    fig, ax = plt.subplots(figsize=(5, 4))
    for n, ens in out["ensembles"].items():
        for t, row in ens["by_time"].items():
            a = np.sort([v for v in row["critical_angles_deg"] if v is not None])
            ax.step(a, np.arange(1, len(a) + 1) / max(len(a), 1), where="post",
                    label=f"N = {n}, watched t = {t}")
    ax.axvline(5.8, color="gray", ls="--", label="thesis median")
    ax.set_xlabel("critical angle (deg)")
    ax.set_ylabel("cumulative probability")
    ax.set_title("Fig. 2.14: the same piles watched longer", fontsize=9)
    ax.legend(fontsize=6)
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, files[0], dpi=120)
    reporting.RESULTS.write_json(files[1], out)
    return 0


def _com_path(args) -> int:
    """Fig. 2.13: the centre of mass of one N = 200 pile (seed 0) through the preparation
    (RSA, equilibration, sedimentation under g_sed = 0.3) and then under g = 0.15 tilted by each
    of ``--path-tilts`` (b = 0), watched for t_hold. A pile below its critical angle creeps a
    little and jiggles in place; above it the centre of mass runs away."""
    files = [os.path.join(ROOT, "figures", f"critical_angles_com_path{args.tag}.{ext}")
             for ext in ("png", "json")]
    reporting.RESULTS.check(files)
    t0 = time.perf_counter()
    times, hold = ((67.0, 133.0, 200.0), 1000.0) if args.full else (QUICK_TIMES, 200.0)
    tilts_deg = [float(t) for t in args.path_tilts.split(",")]
    trace = []
    pile, channel = protocols.sedimented_pile(200, seed=0, bridges=False, times=times,
                                              trace=trace)
    scene = wetjax.Scene(channel, drag=True, body_forces="gravity")
    dt = 5e-4
    params = wetjax.Params(dt=dt, gravity=0.15, drag=args.tilt_drag,
                           tilt=np.radians(tilts_deg))
    states = wetjax.initial_states(scene, [pile] * len(tilts_deg), params)
    result = wetjax.run(scene, states, params, int(round(hold / dt)),
                        wetjax.Record(("center_of_mass",), every=int(round(0.5 / dt))))
    com = np.asarray(result["center_of_mass"])  # (tilts, records, 2): a batch, even of one
    offset = float(trace[-1][1]["time"][-1])  # the tilted run's clock starts at 0
    out = {"setting": "full" if args.full else "quick", "n": 200, "seed": 0, "times": times,
           "gravity": 0.15, "sedimentation_gravity": 0.3, "tilt_drag": args.tilt_drag,
           "hold_time": hold, "dt": dt,
           "command": "python experiments/critical_angles.py --com-path"
           + (" --full" if args.full else "")
           + (f" --path-tilts {args.path_tilts}" if args.path_tilts != "4,10" else ""),
           "note": "centre of mass of the mobile disks (unwrapped x); the floor disks are "
           "immobilized at the end of the preparation, so the tilted path starts from the "
           "mobile disks' centre",
           "preparation": [{"stage": name, "time": np.asarray(rec["time"]).tolist(),
                            "center_of_mass": np.asarray(rec["center_of_mass"]).tolist()}
                           for name, rec in trace],
           "tilted": []}
    for k, tilt in enumerate(tilts_deg):
        path = com[k]
        late = path[len(path) // 2:]
        moved = float(path[-1, 0] - path[0, 0])
        out["tilted"].append({
            "tilt_deg": tilt, "time": (offset + np.asarray(result["time"])[k]).tolist(),
            "center_of_mass": path.tolist(), "downhill_displacement": moved,
            "late_range": (late.max(axis=0) - late.min(axis=0)).tolist(),
            "ran_away": bool(moved > 0.5)})
        print(f"theta = {tilt:g} deg: centre of mass moved {moved:.4g} downhill; over the "
              f"second half it stays within {np.round(late.max(0) - late.min(0), 5)}",
              flush=True)
    out["seconds"] = time.perf_counter() - t0
    _plot_com_path(out, files[0])
    reporting.RESULTS.write_json(files[1], out)
    return 0


def _plot_com_path(out: dict, path: str) -> None:
    fig, (ax, right) = plt.subplots(1, 2, figsize=(10, 4.2))
    prep = np.concatenate([np.asarray(p["center_of_mass"]) for p in out["preparation"]])
    ax.plot(prep[:, 0], prep[:, 1], "-", color="tab:red", lw=1, label="preparation")
    ax.plot(prep[0, 0], prep[0, 1], "o", color="tab:red", ms=4)
    held = [r for r in out["tilted"] if not r["ran_away"]]
    for row in held:
        p = np.asarray(row["center_of_mass"])
        ax.plot(p[:, 0], p[:, 1], "-", lw=1, label=f"theta = {row['tilt_deg']:g} deg, "
                f"g = 0.15 (held for t = {out['hold_time']:g})")
    ax.set_xlabel("X (centre of mass)")
    ax.set_ylabel("Y (centre of mass)")
    ax.set_title(f"Fig. 2.13: N = 200, L = 18, f_LB = 0 ({out['setting']})", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    if held:
        inset = ax.inset_axes([0.55, 0.5, 0.4, 0.38])
        p = np.asarray(held[0]["center_of_mass"])
        late = p[len(p) // 2:]
        inset.plot(late[:, 0] - late[0, 0], late[:, 1] - late[0, 1], "-", lw=0.5)
        inset.set_xlabel("dX, second half of the hold", fontsize=6)
        inset.set_ylabel("dY", fontsize=6)
        inset.tick_params(labelsize=5)
    for row in out["tilted"]:
        p = np.asarray(row["center_of_mass"])
        t = np.asarray(row["time"])
        right.semilogy(t - t[0], np.maximum(np.abs(p[:, 0] - p[0, 0]), 1e-6), "-", lw=1,
                       label=f"theta = {row['tilt_deg']:g} deg"
                             + (" (runs away)" if row["ran_away"] else " (holds)"))
    right.axhline(0.5, color="gray", ls="--", lw=0.8, label="runaway criterion")
    right.set_xlabel("time since the tilt")
    right.set_ylabel("|downhill displacement| of the centre of mass")
    right.legend(fontsize=7)
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    return reporting.exit_code(lambda: _main(argv), "critical_angles.py")


if __name__ == "__main__":
    sys.exit(main())
