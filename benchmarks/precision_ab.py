"""What each precision mode costs: the N = 506 benchmark system of compare.py, dry and wet, in
float64, mixed (float64 state, float32 pair arithmetic) and float32, chunks of the modes
alternating in one process on one core (this VM's speed drifts by tens of percent within
minutes, so separate runs cannot resolve the ratios). Writes benchmarks/results/precision_ab.json.

    python benchmarks/precision_ab.py [--repeats 20] [--n 506] [--core 0] [--replicas 16]

``--replicas R``: a vmapped batch of R copies of the system per mode (the ensemble case of
compare.py's two-process rows, one process's share), written to precision_ab_R<R>.json.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

MODES = ("float64", "mixed", "float32")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--n", type=int, default=506)
    ap.add_argument("--core", type=int, default=0, help="the one core to run on (default 0)")
    ap.add_argument("--replicas", type=int, default=1)
    ap.add_argument("--out")
    ap.add_argument("--force", action="store_true",
                    help="replace the JSON an earlier run wrote (else the run refuses)")
    args = ap.parse_args(argv)
    from wetjax.io.results import ResultFiles

    default_name = ("precision_ab.json" if args.replicas == 1 else
                    f"precision_ab_R{args.replicas}.json")
    if args.out is None:
        args.out = os.path.join(HERE, "results", default_name)
    results = ResultFiles(args.force)
    results.check(args.out)  # before the measurement, not after it
    import compare
    import jax
    import numpy as np
    from averaging_cost import bootstrap_ci

    import wetjax as wj

    wj.enable_float64()
    import wetjax.sim.runner  # noqa: F401  -- load the engine before timing

    wj.cores.use_cores([args.core])
    n, steps = args.n, args.steps
    particles, box = compare.benchmark_system(n)
    params = wj.Params(dt=1e-4, stiffness=1e3, rupture_separation=0.1)
    cases = {}
    for wet in (False, True):
        for mode in MODES:
            scene = wj.Scene(wj.PeriodicBox(box), repulsion="nonlinear_spring",
                             bridges="minimal" if wet else None, dtype=mode)
            t0 = time.perf_counter()
            st = (wj.initial_state(scene, particles, params) if args.replicas == 1 else
                  wj.initial_states(scene, particles, params, batch_size=args.replicas))
            for _ in range(2):  # compile, then absorb a neighbour-list growth
                st = wj.run(scene, st, params, steps, chunk_steps=steps).state
            jax.block_until_ready(st.derivatives)
            cases[("wet" if wet else "dry", mode)] = {
                "scene": scene, "state": st, "times": [],
                "first_two_chunks_s": time.perf_counter() - t0}
    for _ in range(args.repeats):
        for case in cases.values():
            t0 = time.perf_counter()
            res = wj.run(case["scene"], case["state"], params, steps, chunk_steps=steps)
            jax.block_until_ready(res.state.derivatives)
            case["times"].append(time.perf_counter() - t0)
            case["state"] = res.state
    out = {"command": "python benchmarks/precision_ab.py" + (
               f" --repeats {args.repeats}" if args.repeats != 20 else "")
               + (f" --n {n}" if n != 506 else "") + (f" --core {args.core}" if args.core else "")
               + (f" --replicas {args.replicas}" if args.replicas != 1 else "")
               + (f" --steps {steps}" if steps != 4000 else "")
               + (f" --out {os.path.relpath(args.out, os.path.dirname(HERE))}"
                  if os.path.basename(args.out) != default_name else ""),
           "date": time.strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} CPU",
           "n": n, "replicas": args.replicas, "steps_per_chunk": steps, "repeats": args.repeats,
           "rows": []}
    for (kind, mode), case in cases.items():
        base = cases[(kind, "float64")]["times"]
        med = float(np.median(case["times"]))
        out["rows"].append({
            "scene": kind, "dtype": mode,
            "ns_per_disk_step": med / steps / (n * args.replicas) * 1e9,
            "time_over_float64": med / float(np.median(base)),
            "time_over_float64_95ci": bootstrap_ci(base, case["times"]),
            "first_two_chunks_s": case["first_two_chunks_s"], "chunk_seconds": case["times"]})
    results.write_json(args.out, out)
    for r in out["rows"]:
        print(f"{r['scene']} {r['dtype']:8s} {r['ns_per_disk_step']:6.1f} ns/disk-step, "
              f"{r['time_over_float64']:.3f}x float64 (95 % {r['time_over_float64_95ci'][0]:.3f}"
              f"-{r['time_over_float64_95ci'][1]:.3f})")
    return 0


if __name__ == "__main__":
    from wetjax.io.results import exit_code

    sys.exit(exit_code(main, "precision_ab.py"))
