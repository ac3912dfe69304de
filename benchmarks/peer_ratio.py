"""wetjax against LAMMPS with both on one core, runs alternating: the ratio each issue target
is stated in, with an interval. compare.py runs every row once in its own process, and this VM
drifts by 10-60 % between processes, LAMMPS included (its one-process time ranged 23-51 ns per
disk-step at N = 506 over a week of tables), so a ratio of two rows taken minutes apart is not
resolved to better than that. Here one wetjax process (compiled once) and LAMMPS subprocesses
take turns on the same core: per repeat one LAMMPS run ("Loop time", no set-up) and one chunk
each of wetjax dry and wet, all of the same number of steps (float64, compare.py's system:
phi = 0.70, nonlinear spring, dt = 1e-4, T = 1). Each repeat's ratio uses times measured
within seconds of each other; the interval is a bootstrap over the repeats of the median
ratio. Writes benchmarks/peer_ratio.json.

    python benchmarks/peer_ratio.py [--n 506 5060] [--repeats 10] [--core 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import compare  # noqa: E402


def median_ci(ratios, resamples: int = 10_000) -> list[float]:
    """95 % bootstrap interval of the median of per-repeat ratios (seed 0)."""
    import numpy as np

    r = np.asarray(ratios, float)
    rng = np.random.default_rng(0)
    draws = [np.median(r[rng.integers(0, len(r), len(r))]) for _ in range(resamples)]
    return [float(x) for x in np.percentile(draws, [2.5, 97.5])]


def measure(n: int, args) -> dict:
    import jax
    import numpy as np

    import wetjax as wj

    params = wj.Params(dt=1e-4, stiffness=1e3, rupture_separation=0.1)
    particles, box = compare.benchmark_system(n)
    # chunks of >= 1000 steps (several list rebuilds at every N), LAMMPS the same steps
    steps = max(1000, int(args.disk_steps / n))
    systems = {}
    for wet in (False, True):
        scene = wj.Scene(wj.PeriodicBox(box), repulsion="nonlinear_spring",
                         bridges="minimal" if wet else None)
        state = wj.initial_state(scene, particles, params)
        # compile, and absorb the first overflow repair (as compare.py's second chunk does)
        for _ in range(2):
            state = wj.run(scene, state, params, steps, chunk_steps=steps).state
        systems["wet" if wet else "dry"] = [scene, state]

    def wetjax_chunk(name: str) -> float:
        scene, state = systems[name]
        t0 = time.perf_counter()
        state = wj.run(scene, state, params, steps, chunk_steps=steps).state
        jax.block_until_ready(state.derivatives)
        systems[name][1] = state
        return (time.perf_counter() - t0) / (steps * n) * 1e9

    def lammps_run() -> float:
        row = compare.case_lammps(n, steps, 1, core=args.core)
        return row["ns_per_disk_step"]

    times = {"lammps": [], "dry": [], "wet": []}
    for _ in range(args.repeats):
        times["lammps"].append(lammps_run())
        times["dry"].append(wetjax_chunk("dry"))
        times["wet"].append(wetjax_chunk("wet"))
    lam = np.asarray(times["lammps"])
    out = {"N": n, "wetjax_steps_per_chunk": steps, "lammps_steps_per_run": steps,
           "ns_per_disk_step": {k: [float(x) for x in v] for k, v in times.items()},
           "lammps_median_ns": float(np.median(lam))}
    for name in ("dry", "wet"):
        ratio = np.asarray(times[name]) / lam
        out[f"{name}_over_lammps"] = {"median": float(np.median(ratio)),
                                      "ci95": median_ci(ratio),
                                      "min": float(ratio.min()), "max": float(ratio.max())}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[506])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--disk-steps", type=float, default=1e7,
                    help="disk-steps per chunk and per LAMMPS run (at least 1000 steps)")
    compare.add_one_core_arguments(ap, "peer_ratio.json")
    args = ap.parse_args(argv)
    if compare.lammps_bin("lmp") is None:
        raise SystemExit("no LAMMPS (lmp) next to this Python: pip install -e '.[bench]'")
    results, out = compare.one_core_start(args, __doc__, "peer_ratio.py", argv,
                                          repeats=args.repeats, date=time.strftime("%Y-%m-%d"))
    for n in args.n:
        entry = measure(n, args)
        out["systems"].append(entry)
        print({k: entry[k] for k in ("N", "lammps_median_ns", "dry_over_lammps",
                                     "wet_over_lammps")}, flush=True)
    print("wrote", results.write_json(args.out, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
