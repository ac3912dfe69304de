"""Time and peak memory of a reverse-mode gradient through a long wet run, against the forward run.

    python benchmarks/gradient_cost.py                    # 1e5 steps, N = 506 (peer packing)
    python benchmarks/gradient_cost.py --steps 20000      # shorter

System: the peer's 506-disk packing at phi = 0.70 (benchmarks/compare.py), minimal bridges
(f_LB = 1, S_c = 0.1), drag b = 0.5, Gaussian start at T = 1, dt = 1e-4. The scalar is the final
kinetic energy; the gradient is with respect to (S_c, f_LB, b). ``wetjax.simulate`` rematerialises
every record interval (``--every``), so reverse mode stores one state per interval plus one
interval's tape. Forward and gradient run in separate processes (peak RSS each) and are timed
after compilation. Writes benchmarks/results/gradient_cost.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)


def case(mode: str, steps: int, every: int, cores: str) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from compare import benchmark_system, peak_mib

    import wetjax as wj

    wj.enable_float64()  # as the benchmarks always ran (float32 scenes run in float32 anyway)
    import wetjax.sim.runner  # noqa: F401  -- load the engine (jax-md) before any timing

    if cores != "all":
        wj.cores.use_cores(int(c) for c in cores.split(","))

    particles, box = benchmark_system(506)
    scene = wj.Scene(wj.PeriodicBox(box), bridges="minimal", drag=True)
    record = wj.Record(("kinetic_energy",), every=every)
    base = wj.Params(dt=1e-4, rupture_separation=0.1, drag=0.5)
    state = wj.initial_state(scene, particles, base, extra_capacity=4)

    def final_energy(x):
        p = base.replace(rupture_separation=x[0], capillary_force=x[1], drag=x[2])
        _, rec = wj.simulate(scene, state, p, steps, record)
        return rec["kinetic_energy"][-1]

    x0 = jnp.asarray([0.1, 1.0, 0.5])
    if mode == "run":  # the forward runner (no tape, no rematerialisation), for reference
        p = base.replace(rupture_separation=0.1, capillary_force=1.0, drag=0.5)
        chunk = steps // 4
        res = wj.run(scene, state, p, chunk, record, chunk_steps=chunk)  # compile
        t0 = time.perf_counter()
        res = wj.run(scene, state, p, steps, record, chunk_steps=chunk)
        seconds = time.perf_counter() - t0
        return {"mode": mode, "steps": steps, "record_every": every, "seconds": seconds,
                "compile_s": float("nan"), "peak_mib": peak_mib(),
                "value": float(res["kinetic_energy"][-1]), "gradient": None}
    fn = jax.jit(final_energy if mode == "forward" else jax.value_and_grad(final_energy))
    t0 = time.perf_counter()
    compiled = fn.lower(x0).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(x0))
    seconds = time.perf_counter() - t0
    value = out if mode == "forward" else out[0]
    grad = None if mode == "forward" else np.asarray(out[1]).tolist()
    return {"mode": mode, "steps": steps, "record_every": every, "seconds": seconds,
            "compile_s": compile_s, "peak_mib": peak_mib(), "value": float(value),
            "gradient": grad}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=("forward", "gradient", "run"))
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--cores", default="0",
                    help="cores to confine both runs to (default: core 0; 'all': XLA's default)")
    ap.add_argument("--force", action="store_true",
                    help="replace the JSON an earlier run wrote (else the run refuses)")
    ap.add_argument("--readme-only", action="store_true",
                    help="only rewrite the performance page's block from the stored JSON")
    args = ap.parse_args(argv)
    if args.readme_only:
        with open(os.path.join(HERE, "results", "gradient_cost.json")) as f:
            write_readme(json.load(f))
        return 0
    if args.case:
        print(json.dumps(case(args.case, args.steps, args.every, args.cores)))
        return 0
    from wetjax.io.results import ResultFiles

    results = ResultFiles(args.force)
    results.check(os.path.join(HERE, "results", "gradient_cost.json"))  # before the measurement
    rows = {}
    for mode in ("forward", "gradient", "run"):
        out = subprocess.run([sys.executable, __file__, "--case", mode, "--steps",
                              str(args.steps), "--every", str(args.every), "--cores",
                              args.cores],
                             capture_output=True, text=True,
                             env=dict(os.environ, **({} if args.cores == "all"
                                                     else {"WETJAX_CORES": args.cores})))
        if out.returncode:
            sys.stderr.write(out.stderr[-4000:])
            return 1
        rows[mode] = json.loads(out.stdout.strip().splitlines()[-1])
        r = rows[mode]
        print(f"{mode:8s}: {r['seconds']:.1f} s, compile {r['compile_s']:.1f} s, peak "
              f"{r['peak_mib']:.0f} MiB", flush=True)
    ratio = rows["gradient"]["seconds"] / rows["forward"]["seconds"]
    ratio_run = rows["gradient"]["seconds"] / rows["run"]["seconds"]
    print(f"gradient / forward time = {ratio:.2f} (against wetjax.run: {ratio_run:.2f})")
    import jax

    result = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}",
              "command": "python benchmarks/gradient_cost.py"
              + (f" --steps {args.steps}" if args.steps != 100_000 else "")
              + (f" --cores {args.cores}" if args.cores != "0" else ""),
              "cores": args.cores,
              "time_ratio": ratio, "time_ratio_to_run": ratio_run, **rows}
    results.write_json(os.path.join(HERE, "results", "gradient_cost.json"), result)
    write_readme(result)
    return 0


def write_readme(result: dict) -> None:
    """The performance page's gradient-cost block, from the JSON alone."""
    sys.path.insert(0, os.path.join(os.path.dirname(HERE), "experiments"))
    import reporting

    f, g, r = result["forward"], result["gradient"], result["run"]
    steps, every, cores = f["steps"], f["record_every"], result["cores"]
    ratio, ratio_run = result["time_ratio"], result["time_ratio_to_run"]
    reporting.replace_readme_block("gradient-cost", "\n".join([
        f"Generated by `{result['command']}` on {result['machine']} (506 wet disks, "
        f"{steps} steps, one state stored per {every} steps, both runs on "
        f"{'core ' + cores if cores != 'all' else 'all cores'}):", "",
        "| run | seconds | compile s | peak MiB |", "|---|---|---|---|",
        f"| forward (`simulate`, the function differentiated) | {f['seconds']:.1f} | "
        f"{f['compile_s']:.1f} | {f['peak_mib']:.0f} |",
        f"| value and gradient (3 parameters) | {g['seconds']:.1f} | {g['compile_s']:.1f} | "
        f"{g['peak_mib']:.0f} |",
        f"| forward runner (`wetjax.run`, same run) | {r['seconds']:.1f} | - | "
        f"{r['peak_mib']:.0f} |", "",
        f"Gradient / forward time: {ratio:.2f} (against `wetjax.run`: {ratio_run:.2f}; one "
        "timing of each, after compilation)." + _gradient_note(g)]),
        title="Gradient cost")


def _gradient_note(g: dict) -> str:
    """What the timed gradient is worth: over a long run of a chaotic gas the adjoint grows
    exponentially (the largest Lyapunov exponent), so the number is a cost, not an answer."""
    grad = [abs(x) for x in g.get("gradient") or [] if x is not None]
    if not grad:
        return ""
    largest = max(grad)
    if largest > 1e6:
        return (f" The gradient itself reaches {largest:.1e}: over this many steps the chaotic "
                "gas's adjoint grows without bound, so the row prices the reverse pass; usable "
                "gradients of dynamics come from short windows or the quasi-static routes "
                "(README, gradient rows).")
    return f" Largest gradient component {largest:.3g}."


if __name__ == "__main__":
    from wetjax.io.results import exit_code

    sys.exit(exit_code(main, "gradient_cost.py"))
