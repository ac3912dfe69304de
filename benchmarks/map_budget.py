"""What made XLA crash "at random" while compiling (issue 39, point 2): the per-process limit on
memory mappings.

XLA's CPU backend maps each compiled program's sections separately. A worker process keeps
compiling small programs and keeps them alive (one jitted function, one program per input
shape, as jit caches do) and reports /proc/self/maps every 200 programs, until it has compiled
``--programs`` or dies. Without wetjax's budget it dies when the count reaches
``vm.max_map_count``: "LLVM compilation error: Cannot allocate memory", then SIGSEGV. With
``wetjax.sim.compile_budget.release_if_near_limit()`` called every 100 programs (what
``wetjax.run`` does before each run) it drops the caches at 60 % of the limit and goes on.

    python benchmarks/map_budget.py                  # both variants, 5000 programs (~40 min)
    python benchmarks/map_budget.py --programs 2000  # the growth rate only (no crash)
    python benchmarks/map_budget.py --variants with --out benchmarks/results/map_budget_with.json

Writes benchmarks/results/map_budget.json (or ``--out``; refusing to replace it without
--force): per variant the programs compiled, the mappings at the end, mappings per program
(a fit over the reports), the exit status (negative: the signal), and the releases; the
machine's vm.max_map_count and the JAX version.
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


def _worker(programs: int, release: bool) -> int:
    import jax
    import jax.numpy as jnp

    from wetjax.sim import compile_budget

    fn = jax.jit(lambda x: jnp.sin(x) * 2.0 + jnp.cumsum(x) ** 2)
    for i in range(programs):
        fn(jnp.ones(i + 1)).block_until_ready()
        if release and i % 100 == 99:
            compile_budget.release_if_near_limit()
        if i % 200 == 0 or i == programs - 1:
            print(json.dumps(dict(programs=i + 1, maps=compile_budget.map_count(),
                                  releases=compile_budget.releases)), flush=True)
    return 0


def _variant(programs: int, release: bool) -> dict:
    t0 = time.time()
    cmd = [sys.executable, __file__, "--worker", str(programs)] + (["--release"] if release else [])
    proc = subprocess.run(cmd, capture_output=True, text=True)
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    errors = sorted({line.split("]", 1)[-1].strip() for line in proc.stderr.splitlines()
                     if "LLVM compilation error" in line})
    growth = [r for r in reports if r["releases"] == 0]
    per_program = None
    if len(growth) >= 2:
        per_program = ((growth[-1]["maps"] - growth[0]["maps"])
                       / (growth[-1]["programs"] - growth[0]["programs"]))
    last = reports[-1] if reports else {}
    return dict(release=release, programs_asked=programs, programs_done=last.get("programs"),
                maps_at_last_report=last.get("maps"), maps_per_program=per_program,
                releases=last.get("releases"), exit_status=proc.returncode,
                llvm_errors=errors, wall_s=time.time() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worker", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--release", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--programs", type=int, default=5000)
    ap.add_argument("--variants", default="without,with",
                    help="comma-separated: without (no budget), with (release_if_near_limit)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "map_budget.json"),
                    help="the JSON to write (a single variant's run beside the stored pair)")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args.worker, args.release)
    import jax

    from wetjax.io.results import ResultFiles
    from wetjax.sim import compile_budget

    results = ResultFiles(args.force)
    path = args.out
    results.check(path)
    out = dict(command="python benchmarks/map_budget.py " + " ".join(argv or sys.argv[1:]),
               date=time.strftime("%Y-%m-%d %H:%M"), machine=f"{platform.machine()}, "
               f"{os.cpu_count()} cores", jax=jax.__version__,
               max_map_count=compile_budget.max_map_count(),
               headroom=compile_budget.HEADROOM, variants={})
    for name in args.variants.split(","):
        out["variants"][name] = r = _variant(args.programs, name == "with")
        print(name, r, flush=True)
        results.write_json(path, out)  # after each variant: a long run keeps what it measured
    return 0


if __name__ == "__main__":
    sys.exit(main())
