"""What would chapter 4's batched programs cost in the full setting on one CPU core (issue 43's
time-to-answer table)? The full setting's parts run for hours to days here, so they were not
run; this script measures the cost per replica and time unit of the driven box (Table 4.1:
phi = 0.7, L = 18, N = 280, dt = 5e-4, the ensemble's averages and energy records) at each
batch size a part of the quick or the full setting runs as one program, and predicts each part's
wall time from it (:func:`predict`): the quick run's measured wall time scaled by the
replica-time and the batch's cost per replica, and, for ``ensemble`` and ``dt``, the rate alone
times the replica-time, which the quick runs' own wall times check. The quick predictions are
checked against the quick runs' own wall times (figures/isochoric_<part>.json). The replicas
are one prepared box at the setting's amplitudes, warmed for ``--warm`` time units after the
drive is switched on; timed chunks alternate over the batch sizes, each from the same warmed
state. Writes benchmarks/results/chapter4_rates.json.

    python benchmarks/chapter4_rates.py [--repeats 3] [--steps 10000] [--warm 5] [--core 0]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tomllib

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

import compare  # noqa: E402

SETTINGS = os.path.join(ROOT, "experiments", "isochoric", "settings")
FIGURES = os.path.join(ROOT, "figures")


def setting(name: str) -> dict:
    with open(os.path.join(SETTINGS, f"{name}.toml"), "rb") as f:
        return tomllib.load(f)


def quick_run(part: str) -> dict:
    """The stored quick run of ``part`` (its JSON; ``wall_s``: its wall time)."""
    with open(os.path.join(FIGURES, f"isochoric_{part}.json")) as f:
        return json.load(f)


def workloads(quick: dict, full: dict) -> list[dict]:
    """Each part's batch size and replica-time factor against its quick run, in both settings:
    ``ensemble`` and ``dt`` run seeds x amplitudes for the ensemble's duration (``dt`` at half
    the step); the ramps ``freeze_dwell`` and ``thesis_ramp_dwell`` run their seeds, plateau
    after plateau, for a plateau count that only the run decides (the quick run's is assumed)."""
    rows = []
    for name, s in (("quick", quick), ("full", full)):
        for part, seeds, amplitudes, dt_factor in (("ensemble", "seeds", "ensemble_amplitudes", 1),
                                                   ("dt", "dt_seeds", "dt_amplitudes", 2)):
            rows.append({"part": part, "setting": name,
                         "replicas": s[seeds] * len(s[amplitudes]),
                         "time_per_replica": s["ensemble_duration"], "dt_factor": dt_factor,
                         "time_factor": s["ensemble_duration"] / quick["ensemble_duration"]})
        for part, seeds, dwell in (("freeze_dwell", "freeze_dwell_seeds", "freeze_dwell"),
                                   ("thesis_ramp_dwell", "thesis_ramp_seeds",
                                    "thesis_ramp_dwell")):
            rows.append({"part": part, "setting": name, "replicas": s[seeds],
                         "time_factor": s[dwell] / quick[dwell]})
    return rows


def predict(rows: list[dict], rate: dict) -> None:
    """Each row's predicted wall time (what the part's ``wall_s`` counts), two ways:
    ``from_rate_s``, the measured early rate times the replica-time (``ensemble`` and ``dt``
    only), and ``scaled_s``, the quick run's measured wall time scaled by the replica-time and
    by the batch's measured cost per replica (rate(R_full) / rate(R_quick)), which carries
    whatever the rate misses of the quick run (its late states, its compiles, the other job on
    the machine) but also the code and load of the quick run's day: the stored quick runs of
    chapter 4 are from 2026-12-18, and the quick ensemble rerun on 2026-12-25 took 337 s
    against its 1491 s, with the same Delta v_y bit for bit."""
    for r in rows:
        if r["replicas"] not in rate:
            continue
        q = next(x for x in rows if x["part"] == r["part"] and x["setting"] == "quick")
        r["s_per_replica_time"] = rate[r["replicas"]]
        if "time_per_replica" in r:
            r["from_rate_s"] = (rate[r["replicas"]] * r["dt_factor"] * r["replicas"]
                                * r["time_per_replica"])
        r["scaled_s"] = (quick_run(r["part"])["wall_s"] * r["time_factor"] * r["replicas"]
                         * rate[r["replicas"]] / (q["replicas"] * rate[q["replicas"]])
                         if q["replicas"] in rate else None)
        if r["setting"] == "quick":
            r["measured_s"] = quick_run(r["part"])["wall_s"]


def measure(args) -> dict:
    import jax
    import numpy as np

    import wetjax as wj
    from wetjax import driven_box as box

    quick, full = setting("quick"), setting("full")
    t0 = time.perf_counter()
    prepared = wj.protocols.isochoric_box(quick["phi"], quick["L"], seed=0, dt=quick["prep_dt"])
    prep_s = time.perf_counter() - t0
    dt = quick["dt"]
    window = args.window or quick["window"]
    average = box.box_average(dt, window, quantities=(*box.SCALARS, "profile_velocity"))
    record = wj.Record(("total_energy", "energy_injected", "energy_dissipated"),
                       every=box.steps_for(window, dt))
    rows = workloads(quick, full)
    amplitudes = np.asarray(full["ensemble_amplitudes"])
    sizes = sorted({r["replicas"] for r in rows} & set(args.sizes or [r["replicas"] for r in rows]))
    warmed, compile_s = {}, {}
    for size in sizes:  # the full grid's amplitudes, cycled: solids and fluids in proportion
        p = prepared.params.replace(dt=dt, drive_amplitude=np.resize(amplitudes, size))
        batch = wj.replicate(prepared.scene, [prepared.state] * size)
        t1 = time.perf_counter()
        state = wj.run(prepared.scene, batch, p, box.steps_for(args.warm, dt), record,
                       chunk_steps=args.steps, average=average).state
        compile_s[size] = time.perf_counter() - t1
        warmed[size] = (p, state)

    def chunk(size) -> float:
        p, state = warmed[size]
        t1 = time.perf_counter()
        out = wj.run(prepared.scene, state, p, args.steps, record, chunk_steps=args.steps,
                     average=average).state
        jax.block_until_ready(out.derivatives)
        return time.perf_counter() - t1

    seconds = {size: [] for size in sizes}
    for _ in range(args.repeats):
        for size in sizes:
            seconds[size].append(chunk(size))
    span = args.steps * dt
    rate = {size: float(np.median(s)) / (size * span) for size, s in seconds.items()}
    predict(rows, rate)
    return {"N": prepared.n, "dt": dt, "warm_time": args.warm, "steps_per_chunk": args.steps,
            "prepare_one_box_s": prep_s, "compile_and_warm_s": compile_s,
            "chunk_s": seconds, "s_per_replica_time": rate,
            "ns_per_disk_step": {size: v * dt * 1e9 / prepared.n for size, v in rate.items()},
            "parts": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10_000,
                    help="a multiple of the window")
    ap.add_argument("--window", type=float, default=None,
                    help="averaging window (default: the settings', 5 time units; shorter only "
                    "to try the script)")
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="only these batch sizes (default: every part's)")
    ap.add_argument("--warm", type=float, default=5.0, help="time units after switch-on")
    compare.add_one_core_arguments(ap, "chapter4_rates.json")
    args = ap.parse_args(argv)
    results, out = compare.one_core_start(args, __doc__, "chapter4_rates.py", argv,
                                          repeats=args.repeats, steps=args.steps,
                                          date=time.strftime("%Y-%m-%d"))
    compare.store(results, args, out, [measure(args)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
