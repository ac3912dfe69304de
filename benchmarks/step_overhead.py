"""Where the gap to LAMMPS sits at small N: the time of one step against N for wetjax (dry and
wet, float64, the fast path) and LAMMPS, both on one core, runs alternating per N. A straight
line t(N) = fixed + per_disk * N separates the cost every step pays whatever N (for wetjax the
dispatch of its ~30-40 XLA kernels inside the compiled loop; for LAMMPS its loop overhead)
from the cost of the work itself. The ratio to LAMMPS at N = 506 (issue target 1) is
(fixed + 506 per_disk) over LAMMPS's; the fit says which of the two terms has to shrink.
compare.py's system (phi = 0.70, nonlinear spring, dt = 1e-4, T = 1; the peer's in.prep
packings, made for each N). Writes benchmarks/results/step_overhead.json.

    python benchmarks/step_overhead.py [--n 64 128 256 506 1012 2024] [--repeats 5] [--core 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import compare  # noqa: E402


def line_fit(n, t) -> dict:
    """Least-squares t = fixed + per_disk * n with standard errors (microseconds per step,
    nanoseconds per disk-step)."""
    import numpy as np

    n, t = np.asarray(n, float), np.asarray(t, float)
    a = np.stack([np.ones_like(n), n], 1)
    coef = np.linalg.lstsq(a, t, rcond=None)[0]
    dof = max(len(n) - 2, 1)
    s2 = float(np.sum((t - a @ coef) ** 2)) / dof
    cov = s2 * np.linalg.inv(a.T @ a)
    return {"fixed_us": float(coef[0]), "fixed_us_error": float(np.sqrt(cov[0, 0])),
            "per_disk_ns": float(coef[1] * 1e3), "per_disk_ns_error": float(np.sqrt(cov[1, 1])
                                                                            * 1e3),
            "points": int(len(n))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[64, 128, 256, 506, 1012, 2024])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=10000)
    compare.add_one_core_arguments(ap, "step_overhead.json")
    args = ap.parse_args(argv)
    if compare.lammps_bin("lmp") is None:
        raise SystemExit("no LAMMPS (lmp) next to this Python: pip install -e '.[bench]'")
    results, out = compare.one_core_start(args, __doc__, "step_overhead.py", argv,
                                          repeats=args.repeats, steps=args.steps,
                                          date=time.strftime("%Y-%m-%d"))
    import jax
    import numpy as np

    import wetjax as wj

    params = wj.Params(dt=1e-4, stiffness=1e3, rupture_separation=0.1)
    for n in args.n:
        particles, box = compare.benchmark_system(n)
        systems = {}
        for wet in (False, True):
            scene = wj.Scene(wj.PeriodicBox(box), repulsion="nonlinear_spring",
                             bridges="minimal" if wet else None)
            state = wj.initial_state(scene, particles, params)
            for _ in range(2):  # compile; absorb the first overflow repair
                state = wj.run(scene, state, params, args.steps, chunk_steps=args.steps).state
            systems["wet" if wet else "dry"] = [scene, state]
        times = {"lammps": [], "dry": [], "wet": []}
        for _ in range(args.repeats):
            row = compare.case_lammps(n, args.steps, 1, core=args.core)
            times["lammps"].append(row["ns_per_disk_step"] * n * 1e-3)
            for name in ("dry", "wet"):
                scene, state = systems[name]
                t0 = time.perf_counter()
                state = wj.run(scene, state, params, args.steps, chunk_steps=args.steps).state
                jax.block_until_ready(state.derivatives)
                times[name].append((time.perf_counter() - t0) / args.steps * 1e6)
                systems[name][1] = state
        entry = {"N": n, "us_per_step": {k: float(np.median(v)) for k, v in times.items()},
                 "all_us_per_step": times,
                 "neighbour_capacity": int(systems["dry"][1].neighbors.max_occupancy)}
        out["systems"].append(entry)
        print(n, {k: round(v, 2) for k, v in entry["us_per_step"].items()}, flush=True)
    ns = [e["N"] for e in out["systems"]]
    out["fits"] = {k: line_fit(ns, [e["us_per_step"][k] for e in out["systems"]])
                   for k in ("lammps", "dry", "wet")}
    print(out["fits"])
    print("wrote", results.write_json(args.out, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
