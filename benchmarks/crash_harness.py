"""How often does XLA crash while compiling wetjax's programs? (issue 39, point 2)

The suite has died at random inside ``backend_compile_and_load`` (a segfault, no Python
error), in different tests, under ``-n 2`` and in a single process alike. This harness
compiles the same programs over and over in fresh worker processes -- each worker builds a wet
batched pile run and a wet channel chunk, runs one chunk, clears every compile cache (JAX's and
the runner's) and starts again -- and counts the workers that die by a signal, per XLA build
variant. Compiles, not steps, are what it measures: the programs are tiny.

    python benchmarks/crash_harness.py                       # every variant, 10 min each
    python benchmarks/crash_harness.py --variants o0 --minutes 30 --processes 2
    python benchmarks/crash_harness.py --worker 5            # one worker: 5 compile rounds

Writes benchmarks/results/crash_harness.json (refusing to replace an earlier file without --force):
per variant the compile rounds done, the workers that crashed (signal numbers), the wall time,
and the crash rate per 1000 rounds with its Poisson 95 % upper bound when none crashed.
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
VARIANTS = {
    # the suite's test build (tests/conftest.py)
    "o0": "--xla_backend_optimization_level=0",
    # users' build (LLVM -O3)
    "default": "",
    # the test build with a 64 MiB main-thread stack (a deep LLVM recursion at -O0 is one
    # candidate trigger; the main thread's stack is sized from RLIMIT_STACK at exec)
    "o0_bigstack": "--xla_backend_optimization_level=0",
}
BIG_STACK = {"o0_bigstack": 64 * 2**20}


def _worker(rounds: int) -> int:
    """Compile-run-forget ``rounds`` times; print one line per finished round."""
    import math

    import jax

    import wetjax as wj
    from wetjax.sim import runner

    wj.enable_float64()
    pile, channel = wj.configurations.regular_pile(1, per_layer=8)
    scene = wj.Scene(channel, bridges="minimal", drag=True, body_forces="gravity")
    tilts = [math.radians(40.0), math.radians(75.0)]
    params = wj.Params(dt=5e-4, gravity=2.0, tilt=tilts, drag=0.5, rupture_separation=0.01)
    gas, box = wj.configurations.random_box(40, 0.4, seed=3)
    gas = wj.configurations.thermal_velocities(gas, 0.05, seed=4)
    wet_box = wj.Scene(box, bridges="minimal")
    for k in range(rounds):
        states = wj.initial_states(scene, [pile, pile], params)
        wj.run(scene, states, params, 200, chunk_steps=100)
        one = wj.initial_state(wet_box, gas, wj.Params(dt=1e-3))
        wj.run(wet_box, one, wj.Params(dt=1e-3), 200, wj.Record(("kinetic_energy",), every=50))
        jax.clear_caches()
        for value in vars(runner).values():  # the runner's compiled-program caches
            if hasattr(value, "cache_clear"):
                value.cache_clear()
        print(f"round {k + 1}", flush=True)
    return 0


def _one_variant(flags: str, minutes: float, processes: int, rounds: int,
                 stack: int | None = None) -> dict:
    """Keep ``processes`` workers busy for ``minutes``; count rounds and crashed workers."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + flags).strip()
    env.pop("WETJAX_CORES", None)
    deadline = time.time() + 60 * minutes
    start = time.time()
    done, crashes, workers, errors = 0, [], 0, []
    running: list[subprocess.Popen] = []

    def grow_stack():
        import resource

        resource.setrlimit(resource.RLIMIT_STACK, (stack, stack))

    def start_one():
        return subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker",
                                 str(rounds)], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True,
                                preexec_fn=grow_stack if stack else None)

    while time.time() < deadline or running:
        while time.time() < deadline and len(running) < processes:
            running.append(start_one())
            workers += 1
        for proc in list(running):
            if proc.poll() is None:
                continue
            out, err = proc.communicate()
            running.remove(proc)
            done += out.count("round ")
            if proc.returncode < 0:
                crashes.append(-proc.returncode)
                where = [line for line in err.splitlines() if "File" in line][:3]
                errors.append({"signal": -proc.returncode, "rounds_before": out.count("round "),
                               "innermost_frames": where})
            elif proc.returncode != 0:
                errors.append({"exit": proc.returncode, "tail": err[-400:]})
        time.sleep(0.5)
    wall = time.time() - start
    rate = 1000.0 * len(crashes) / done if done else None
    # no crash seen: 3 / rounds is the Poisson 95 % upper bound of the rate
    upper = 1000.0 * 3.0 / done if done and not crashes else None
    return dict(xla_flags=flags, stack_bytes=stack, rounds=done, workers=workers,
                crashes=len(crashes), signals=crashes, crashes_per_1000_rounds=rate,
                upper_95_per_1000_rounds=upper, wall_s=wall, failures=errors)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worker", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--minutes", type=float, default=10.0, help="per variant")
    ap.add_argument("--processes", type=int, default=2, help="workers at a time")
    ap.add_argument("--rounds", type=int, default=20, help="compile rounds per worker")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "crash_harness.json"))
    ap.add_argument("--force", action="store_true", help="replace an earlier result file")
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args.worker)
    if os.path.exists(args.out) and not args.force:
        print(f"crash_harness.py: {args.out} exists; --force replaces it", file=sys.stderr)
        return 2
    unknown = [v for v in args.variants.split(",") if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; choose from {sorted(VARIANTS)}")
    import jax

    results = {}
    for name in args.variants.split(","):
        results[name] = _one_variant(VARIANTS[name], args.minutes, args.processes, args.rounds,
                                     BIG_STACK.get(name))
        print(name, {k: v for k, v in results[name].items() if k != "failures"}, flush=True)
    out = dict(command="python benchmarks/crash_harness.py " + " ".join(argv or sys.argv[1:]),
               date=time.strftime("%Y-%m-%d %H:%M"), machine=platform.node(),
               cpus=os.cpu_count(), jax=jax.__version__, load=os.getloadavg(),
               variants=results)
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=1)
    os.replace(tmp, args.out)
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
