"""The fast path's two-level slots against the dense (K, N) slots, chunks alternating in one
process on one core (this VM drifts by tens of percent between processes): compare.py's system
(phi = 0.70, nonlinear spring, dt = 1e-4, T = 1), float64, dry and wet (minimal bridges), at each
N. Both layouts give the same states bit for bit (tests/test_two_level.py); this measures only
their time. Writes benchmarks/results/two_level_ab.json.

    python benchmarks/two_level_ab.py [--n 5060 50600] [--repeats 8] [--steps 384] [--core 0]
"""

from __future__ import annotations

import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import compare  # noqa: E402


def measure(n: int, wet: bool, args) -> dict:
    import jax
    import numpy as np
    from averaging_cost import bootstrap_ci

    import wetjax as wj
    from wetjax.sim import neighbors, runner

    params = wj.Params(dt=1e-4, stiffness=1e3, rupture_separation=0.1)
    particles, box = compare.benchmark_system(n)
    scene = wj.Scene(wj.PeriodicBox(box), repulsion="nonlinear_spring",
                     bridges="minimal" if wet else None)
    state = wj.initial_state(scene, particles, params)
    state = wj.run(scene, state, params, args.steps, chunk_steps=args.steps).state
    times = {False: [], True: []}

    def chunk(two_level: bool) -> float:
        t0 = time.perf_counter()
        jax.block_until_ready(wj.run(scene, state, params, args.steps, chunk_steps=args.steps,
                                     slots="auto" if two_level else "dense").state.derivatives)
        return (time.perf_counter() - t0) / (args.steps * n) * 1e9

    for two_level in (False, True):
        chunk(two_level)  # compile
    for _ in range(args.repeats):
        for two_level in (False, True):
            times[two_level].append(chunk(two_level))
    levels = neighbors.choose_levels(np.asarray(state.neighbors.idx), runner.LEVELS_HEADROOM)
    lo, hi = bootstrap_ci(times[False], times[True])
    return {"N": n, "scene": "wet" if wet else "dry", "K": int(state.neighbors.idx.shape[1]),
            "levels": list(levels) if levels else None,
            "dense_ns_per_disk_step": float(np.median(times[False])),
            "two_level_ns_per_disk_step": float(np.median(times[True])),
            "two_level_over_dense": {"median": float(np.median(times[True])
                                                     / np.median(times[False])),
                                     "ci95": [lo, hi]}}


def main(argv=None) -> int:
    return compare.one_core_main(argv, __doc__, "two_level_ab.py", "two_level_ab.json",
                                 [5060, 50600], 384,
                                 lambda n, args: [measure(n, wet, args) for wet in (False, True)])


if __name__ == "__main__":
    sys.exit(main())
