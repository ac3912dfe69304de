"""What averaging in the loop costs: the wet N = 506 benchmark system of compare.py, run plain
and with issue 17's average (velocity, area-fraction, temperature and stress profiles along x,
a bridge-number histogram, sampled every 10 steps), chunks of the two alternating in one
process on one core (this VM's speed drifts by tens of percent within minutes, so separate
runs cannot resolve a 10 % difference). Writes benchmarks/results/averaging_cost.json.

    python benchmarks/averaging_cost.py [--repeats 15] [--without-stress]

``--without-stress`` leaves the stress profile out (writes averaging_cost_without_stress.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)


def bootstrap_ci(plain, averaged, resamples: int = 10_000) -> list[float]:
    """95 % interval of the ratio of medians, resampling the chunk pairs (seed 0)."""
    import numpy as np

    p, a = np.asarray(plain), np.asarray(averaged)
    rng = np.random.default_rng(0)
    draws = [np.median(a[i]) / np.median(p[i])
             for i in (rng.integers(0, len(p), len(p)) for _ in range(resamples))]
    return [float(x) for x in np.percentile(draws, [2.5, 97.5])]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--without-stress", action="store_true")
    ap.add_argument("--core", type=int, default=0, help="the one core to run on (default 0)")
    ap.add_argument("--force", action="store_true",
                    help="replace the JSON an earlier run wrote (else the run refuses)")
    args = ap.parse_args(argv)
    from wetjax.io.results import ResultFiles

    results = ResultFiles(args.force)
    target = os.path.join(HERE, "results", "averaging_cost_without_stress.json"
                          if args.without_stress else "averaging_cost.json")
    results.check(target)  # before the measurement, not after it
    import compare
    import jax
    import numpy as np

    import wetjax as wj

    wj.enable_float64()
    import wetjax.sim.runner  # noqa: F401  -- load the engine before timing

    wj.cores.use_cores([args.core])
    n, steps = 506, args.steps
    particles, box = compare.benchmark_system(n)
    scene = wj.Scene(wj.PeriodicBox(box), repulsion="nonlinear_spring", bridges="minimal")
    params = wj.Params(dt=1e-4, stiffness=1e3, rupture_separation=0.1)
    profiles = ("profile_velocity", "profile_area_fraction", "profile_temperature",
                "profile_stress")
    if args.without_stress:
        profiles = profiles[:-1]
    average = wj.Average(profiles, sample_every=10, window=steps, blocks=2,
                         bins=wj.Bins(axis=0), histograms=(wj.Histogram("bridges_per_disk"),))
    states = {}
    compile_s = {}
    for name, avg in (("plain", None), ("averaged", average)):
        t0 = time.perf_counter()
        st = wj.initial_state(scene, particles, params)
        for _ in range(2):  # compile, then absorb a neighbour-list growth
            st = wj.run(scene, st, params, steps, chunk_steps=steps, average=avg).state
        jax.block_until_ready(st.derivatives)
        compile_s[name] = time.perf_counter() - t0
        states[name] = st
    times = {"plain": [], "averaged": []}
    for _ in range(args.repeats):
        for name, avg in (("plain", None), ("averaged", average)):
            t0 = time.perf_counter()
            res = wj.run(scene, states[name], params, steps, chunk_steps=steps, average=avg)
            jax.block_until_ready(res.state.derivatives)
            times[name].append(time.perf_counter() - t0)
            states[name] = res.state
    med = {k: float(np.median(v)) for k, v in times.items()}
    ratios = [a / p for a, p in zip(times["averaged"], times["plain"], strict=True)]
    out = {"command": "python benchmarks/averaging_cost.py" + (
               " --without-stress" if args.without_stress else "") + (
               f" --repeats {args.repeats}" if args.repeats != 15 else "") + (
               f" --core {args.core}" if args.core else ""),
           "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} CPU",
           "n": n, "steps_per_chunk": steps, "repeats": args.repeats,
           "ns_per_disk_step": {k: v / steps / n * 1e9 for k, v in med.items()},
           "ratio_of_medians": med["averaged"] / med["plain"],
           "ratio_of_medians_95ci": bootstrap_ci(times["plain"], times["averaged"]),
           "ratio_pairs_median": float(np.median(ratios)),
           "ratio_pairs_quartiles": [float(np.percentile(ratios, 25)),
                                     float(np.percentile(ratios, 75))],
           "first_two_chunks_s": compile_s, "chunk_seconds": times}
    results.write_json(target, out)
    print(json.dumps({k: out[k] for k in ("ns_per_disk_step", "ratio_of_medians",
                                          "ratio_of_medians_95ci",
                                          "ratio_pairs_median", "ratio_pairs_quartiles")}))
    return 0


if __name__ == "__main__":
    from wetjax.io.results import exit_code

    sys.exit(exit_code(main, "averaging_cost.py"))
