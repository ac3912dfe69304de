"""Accuracy study (thesis section 1.3.2, Fig. 1.7, and beyond).

    python experiments/accuracy.py            # quick setting (minutes on 2 cores)
    python experiments/accuracy.py --full     # full setting (longer runs, more dt, A up to 1e6)

Writes figures/accuracy_fig1_7.png, accuracy_work_precision.png, accuracy_stability.png, the
JSON of every plotted number (figures/accuracy.json, with the setting that made it) and the
time-step recommendation table, which it also writes into README.md between the dt-table markers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys

from accuracy_study import energy, stability, time_steps, work
from accuracy_study.common import FIG, SETTINGS
from accuracy_study.tables import write_readme_accuracy
from reporting import RESULTS, add_force, exit_code

from wetjax import stability as guard

# the parts, in the order --only lists them: name -> part(cfg, result), filling result's keys
PARTS = {"fig": energy.part_fig, "work": work.part_work, "stability": stability.part_stability,
         "stiffness": time_steps.part_stiffness, "float32": work.part_float32}
# the figure a part draws, checked with the JSON before anything computes
FIGURES = {"fig": "accuracy_fig1_7.png", "work": "accuracy_work_precision.png",
           "stability": "accuracy_stability.png"}


def parse(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true")
    add_force(ap)
    ap.add_argument("--only", choices=(*PARTS, "readme"), default=None)
    return ap.parse_args(argv)


def header(args, cfg) -> dict:
    """The JSON's record of what made it: setting, its configuration, machine, command."""
    return {
        "setting": cfg["setting"],
        "config": {k: v for k, v in cfg.items()},
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, JAX CPU",
        "command": "python experiments/accuracy.py" + (" --full" if args.full else ""),
        "guard_max_omega_dt": guard.MAX_OMEGA_DT,
    }


def _main(argv=None) -> int:
    args = parse(argv)
    RESULTS.force = args.force
    cfg = dict(SETTINGS["full" if args.full else "quick"])
    os.makedirs(FIG, exist_ok=True)
    path = os.path.join(FIG, "accuracy.json")
    result = json.load(open(path)) if os.path.exists(path) and args.only else {}
    if args.only == "readme":
        write_readme_accuracy(result)
        return 0
    RESULTS.check(path, [os.path.join(FIG, f) for k, f in FIGURES.items()
                         if args.only in (None, k)])
    result.update(header(args, cfg))
    for name, part in PARTS.items():
        if args.only in (None, name):
            part(cfg, result)
    RESULTS.write_json(path, result, default=float)
    write_readme_accuracy(result)
    return 0


def main(argv=None) -> int:
    return exit_code(lambda: _main(argv), "accuracy.py")


if __name__ == "__main__":
    sys.exit(main())
