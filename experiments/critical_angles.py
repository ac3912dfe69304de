"""Fig. 2.14: critical angles of dry bidisperse piles, an ensemble over seeds as one batched
program per bisection step (seeds x bracket points).

    python experiments/critical_angles.py          # quick: N = 200, 300, 20 seeds, short protocol
    python experiments/critical_angles.py --full   # N = 200 and 300, 20 seeds, Table 2.1 times
    python experiments/critical_angles.py --seeds 4 --sizes 200   # a smoke run (~5 min)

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
    args = ap.parse_args(argv)
    reporting.RESULTS.force = args.force
    files = [os.path.join(ROOT, "figures", f"critical_angles{args.tag}.{ext}")
             for ext in ("png", "json")]
    reporting.RESULTS.check(files)
    sizes, seeds = tuple(int(n) for n in args.sizes.split(",")), args.seeds
    if args.full:
        times, t_end, tol = (67.0, 133.0, 200.0), 300.0, 0.03
    else:
        times, t_end, tol = (5.0, 35.0, 50.0), 40.0, 0.06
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


def main(argv=None) -> int:
    return reporting.exit_code(lambda: _main(argv), "critical_angles.py")


if __name__ == "__main__":
    sys.exit(main())
