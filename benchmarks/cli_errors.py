"""How fast the command line reports bad input: each case is a fresh `wetjax` process whose
error must come before JAX is imported (target < 1 s). Median wall time over repeats, and
whether JAX was imported (``-X importtime`` lists every module a process imported).
Writes benchmarks/results/cli_errors.json.

    python benchmarks/cli_errors.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def cases(folder: str) -> dict[str, list[str]]:
    bad = os.path.join(folder, "bad.toml")
    with open(bad, "w") as f:
        f.write('[scene]\nname = "x"\n[geometry]\nbuilder = "regular_pile"\n'
                '[parameters]\ngravty = 1.0\n[[stages]]\nname = "a"\nduration = 1.0\n')
    demo = os.path.join(folder, "demo")
    os.makedirs(demo, exist_ok=True)
    open(os.path.join(demo, "demo_pile.png"), "w").close()
    return {"missing scene file": ["run", os.path.join(folder, "missing.toml")],
            "unknown parameter key": ["run", bad],
            "validate, unknown key": ["validate", bad],
            "demo refusing to overwrite": ["demo", "--out", demo],
            "render of a missing folder": ["render", os.path.join(folder, "nothing")]}


def measure(argv: list[str]) -> tuple[float, int, bool]:
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-X", "importtime", "-m", "wetjax", *argv],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    imported_jax = any(line.rstrip().endswith("| jax") for line in done.stderr.splitlines())
    return wall, done.returncode, imported_jax


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory() as folder:
        for name, argv in cases(folder).items():
            runs = [measure(argv) for _ in range(args.repeats)]
            walls = sorted(r[0] for r in runs)
            rows[name] = dict(argv=" ".join(argv[:1]), median_s=walls[len(walls) // 2],
                              max_s=walls[-1], exit_code=runs[0][1],
                              imported_jax=any(r[2] for r in runs))
            print(f"{name:30s} {rows[name]['median_s']:.2f} s (max {walls[-1]:.2f}), exit "
                  f"{runs[0][1]}, jax imported: {rows[name]['imported_jax']}", flush=True)
    out = dict(rows=rows, repeats=args.repeats, machine=platform.node(), cpus=os.cpu_count(),
               load=os.getloadavg(), date=time.strftime("%Y-%m-%d %H:%M"),
               command="python benchmarks/cli_errors.py")
    with open(os.path.join(HERE, "results", "cli_errors.json"), "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
