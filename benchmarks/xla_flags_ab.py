"""XLA CPU flags against the default, each run a fresh process (flags are read when XLA
starts), the variants alternating repeat by repeat so the VM's drift between processes falls
on all of them alike: compare.py's wetjax case (one core, float64) per variant, and each
variant's median time over the default's, with a bootstrap interval over the repeats (the
ratio of each repeat's pair). Writes benchmarks/results/xla_flags_ab.json.

    python benchmarks/xla_flags_ab.py --flags xla_cpu_prefer_vector_width=512 [--n 506]
        [--wet 0 1] [--repeats 5] [--core 0]

Each variant is one or more flags without their leading dashes, comma-separated.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import compare  # noqa: E402
from peer_ratio import median_ci  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flags", nargs="+", required=True,
                    help="each variant's XLA flags, comma-separated, without leading dashes")
    ap.add_argument("--n", type=int, nargs="+", default=[506])
    ap.add_argument("--wet", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--core", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "xla_flags_ab.json"))
    ap.add_argument("--force", action="store_true",
                    help="replace the JSON an earlier run wrote (else the run refuses)")
    args = ap.parse_args(argv)
    import numpy as np

    from wetjax.io.results import ResultFiles

    results = ResultFiles(args.force)
    results.check(args.out)
    args.flags = [" ".join("--" + f for f in v.split(",")) for v in args.flags]
    variants = [""] + list(args.flags)
    out = {"what": __doc__.split("\n\n")[0], "core": args.core, "repeats": args.repeats,
           "command": "python benchmarks/xla_flags_ab.py " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d"), "systems": []}
    for n in args.n:
        steps = max(1000, min(args.steps, int(1e7 / n)))
        for wet in args.wet:
            times = {v: [] for v in variants}
            for _ in range(args.repeats):
                for v in variants:
                    row = compare.run_case(["wetjax", "--n", str(n), "--steps", str(steps),
                                            "--wet", str(wet), "--cores", str(args.core),
                                            "--chunks", "3"],
                                           {"XLA_FLAGS": v} if v else None)
                    times[v].append(row["ns_per_disk_step"])
            base = np.asarray(times[""])
            entry = {"N": n, "scene": "wet" if wet else "dry", "steps": steps,
                     "ns_per_disk_step": times, "over_default": {}}
            for v in args.flags:
                ratio = np.asarray(times[v]) / base
                entry["over_default"][v] = {"median": float(np.median(ratio)),
                                            "ci95": median_ci(ratio)}
            out["systems"].append(entry)
            print(n, entry["scene"], {v: round(float(np.median(t)), 1) for v, t in times.items()},
                  entry["over_default"], flush=True)
    print("wrote", results.write_json(args.out, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
