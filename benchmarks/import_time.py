"""What a process pays before its first step for importing jax-md (wetjax/_jax_md.py).

jax-md's package ``__init__`` imports every submodule (``energy`` pulls in ``nn``, e3nn and
scipy; ``rigid_body`` runs jitted code at import); wetjax loads only the submodules it names.
Each case runs in a fresh interpreter, alternating, ``--repeats`` times:

- ``jax``: ``import jax`` alone (the floor both others pay);
- ``jax_md_package``: ``import jax_md`` (the package's own ``__init__``);
- ``wetjax_lazy``: ``import wetjax`` and the submodules the engine uses (``partition``,
  ``space``), through wetjax's lazy loader.

    python benchmarks/import_time.py [--repeats 5] [--core 1]

Writes benchmarks/results/import_time.json (median and range per case, seconds of wall time).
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

CASES = {
    "jax": "import jax",
    "jax_md_package": "import jax, jax_md",
    "wetjax_lazy": "import wetjax; from jax_md import partition, space",
}


def time_case(code: str, core: int | None) -> float:
    """Wall seconds of a fresh interpreter that runs ``code`` (pinned to ``core`` if given)."""
    cmd = [sys.executable, "-c", code]
    if core is not None:
        cmd = ["taskset", "-c", str(core), *cmd]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--core", type=int, default=None)
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    from wetjax.io.results import ResultFiles

    results = ResultFiles(args.force)
    path = os.path.join(HERE, "results", "import_time.json")
    results.check(path)
    times = {name: [] for name in CASES}
    for _ in range(args.repeats):
        for name, code in CASES.items():  # alternating, so drifts hit every case alike
            times[name].append(time_case(code, args.core))
    out = {"command": "python benchmarks/import_time.py " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d %H:%M"), "machine": f"{platform.machine()}, "
           f"{os.cpu_count()} cores", "repeats": args.repeats, "core": args.core,
           "cases": {name: {"code": CASES[name], "seconds": t,
                            "median_s": sorted(t)[len(t) // 2], "min_s": min(t),
                            "max_s": max(t)} for name, t in times.items()}}
    results.write_json(path, out)
    print(json.dumps({k: round(v["median_s"], 2) for k, v in out["cases"].items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
