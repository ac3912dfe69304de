"""wetjax against LAMMPS with both on one core, runs alternating: the ratio each issue target
is stated in, with an interval. compare.py runs every row once in its own process, and this VM
drifts by 10-60 % between processes, LAMMPS included (its one-process time ranged 23-51 ns per
disk-step at N = 506 over a week of tables), so a ratio of two rows taken minutes apart is not
resolved to better than that. Here one wetjax process (compiled once) and LAMMPS subprocesses
take turns on the same core: per repeat one LAMMPS run ("Loop time", no set-up) and one chunk
each of wetjax dry and wet, all of the same number of steps (float64, compare.py's system:
phi = 0.70, nonlinear spring, dt = 1e-4, T = 1). Each repeat's ratio uses times measured
within seconds of each other; the interval is a bootstrap over the repeats of the median
ratio. Writes benchmarks/results/peer_ratio.json.

    python benchmarks/peer_ratio.py [--n 506 5060] [--repeats 10] [--core 0] [--readme]
    python benchmarks/peer_ratio.py --readme-only     # the README block from the stored JSON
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


def measure_ensemble(n: int, args) -> dict:
    """Issue 21's target 3 in turns: LAMMPS on two processes (one system each, one per core)
    against the 32-replica float64 ensemble as two one-core processes of 16 replicas each
    (compare.py's row ``wetjax_dry_32_replicas_2_processes``, its processes started afresh each
    repeat and timed after their compile), aggregate disk-steps per second each."""
    import numpy as np

    steps = args.ensemble_steps
    rates = {"lammps_2_processes": [], "wetjax_32_replicas_2_processes": []}
    for _ in range(args.repeats):
        lam = compare.case_lammps(n, 16 * steps, 2)
        rates["lammps_2_processes"].append(lam["disk_steps_per_s"])
        row = compare.run_processes(["--n", str(n), "--steps", str(steps), "--replicas", "16",
                                     "--chunks", "1"], 2)
        rates["wetjax_32_replicas_2_processes"].append(row["disk_steps_per_s"])
    ratio = (np.asarray(rates["lammps_2_processes"])
             / np.asarray(rates["wetjax_32_replicas_2_processes"]))  # time per disk-step ratio
    return {"N": n, "wetjax_steps_per_chunk": steps, "lammps_steps_per_run": 16 * steps,
            "disk_steps_per_s": rates,
            "ensemble_over_lammps_2_processes": {"median": float(np.median(ratio)),
                                                 "ci95": median_ci(ratio),
                                                 "min": float(ratio.min()),
                                                 "max": float(ratio.max())}}


def write_readme(out: dict) -> None:
    """The README's peer-ratio block: per N, LAMMPS's median and each scene's median ratio with
    its 95 % interval, against issue 21's targets."""
    sys.path.insert(0, os.path.join(compare.ROOT, "experiments"))
    import numpy as np
    import reporting

    lines = [f"Generated by `{out['command']}` ({out['date']}, {out['repeats']} repeats, core "
             f"{out['core']}):", "",
             "| N | LAMMPS ns per disk-step (median) | float64 dry / LAMMPS (95 %) | "
             "float64 wet / LAMMPS (95 %) |", "|---|---|---|---|"]
    for e in out["systems"]:
        cells = [f"{e[k]['median']:.2f} ({e[k]['ci95'][0]:.2f}-{e[k]['ci95'][1]:.2f})"
                 for k in ("dry_over_lammps", "wet_over_lammps")]
        lines.append(f"| {e['N']} | {e['lammps_median_ns']:.1f} | {cells[0]} | {cells[1]} |")
    for e in out.get("ensembles", []):
        r = e["ensemble_over_lammps_2_processes"]
        lam = np.median(e["disk_steps_per_s"]["lammps_2_processes"])
        lines += ["", f"32-replica float64 ensemble (N = {e['N']}, two one-core processes of 16) "
                  f"over LAMMPS on two processes ({1e9 / lam:.1f} ns per disk-step aggregate, "
                  f"median), time per disk-step: {r['median']:.2f} ({r['ci95'][0]:.2f}-"
                  f"{r['ci95'][1]:.2f}; {len(e['disk_steps_per_s']['lammps_2_processes'])} "
                  "repeats, both cores, the machine otherwise idle)."]
    reporting.replace_readme_block("peer-ratio", "\n".join(lines),
                                   title="wetjax and LAMMPS alternating on one core")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[506])
    ap.add_argument("--readme", action="store_true", help="also write the README's block")
    ap.add_argument("--ensemble", action="store_true",
                    help="also target 3: the 32-replica ensemble against LAMMPS on 2 processes "
                         "(both cores; needs the machine otherwise idle)")
    ap.add_argument("--ensemble-steps", type=int, default=4000)
    ap.add_argument("--only-ensemble", action="store_true",
                    help="the ensemble comparison alone, added to the stored JSON (--out)")
    ap.add_argument("--readme-only", action="store_true",
                    help="only rewrite the README's block from the stored JSON (--out)")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--disk-steps", type=float, default=1e7,
                    help="disk-steps per chunk and per LAMMPS run (at least 1000 steps)")
    compare.add_one_core_arguments(ap, "peer_ratio.json")
    args = ap.parse_args(argv)
    if args.readme_only:
        import json

        write_readme(json.load(open(args.out)))
        return 0
    if compare.lammps_bin("lmp") is None:
        raise SystemExit("no LAMMPS (lmp) next to this Python: pip install -e '.[bench]'")
    if args.only_ensemble:  # added to the stored single-system JSON, which it keeps
        import json

        from wetjax.io.results import ResultFiles

        out = json.load(open(args.out))
        if out.get("ensembles") and not args.force:
            raise SystemExit(f"{args.out} holds ensemble rows already: --force to replace them")
        out["ensembles"] = [measure_ensemble(n, args) for n in args.n]
        out["ensemble_command"] = "python benchmarks/peer_ratio.py " + " ".join(
            argv or sys.argv[1:])
        print(out["ensembles"], flush=True)
        ResultFiles(True).write_json(args.out, out)
        if args.readme:
            write_readme(out)
        return 0
    results, out = compare.one_core_start(args, __doc__, "peer_ratio.py", argv,
                                          repeats=args.repeats, date=time.strftime("%Y-%m-%d"))
    for n in args.n:
        entry = measure(n, args)
        out["systems"].append(entry)
        print({k: entry[k] for k in ("N", "lammps_median_ns", "dry_over_lammps",
                                     "wet_over_lammps")}, flush=True)
    if args.ensemble:
        out["ensembles"] = [measure_ensemble(n, args) for n in args.n]
    print("wrote", results.write_json(args.out, out))
    if args.readme:
        write_readme(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
