"""Every chapter-2 figure from one command, then the README's claims table.

    python experiments/chapter2.py          # quick settings (about 3 h on one core)
    python experiments/chapter2.py --full   # full settings (for bigger machines)

Runs, in order: Figs. 2.1-2.2 (``wetjax demo``), 2.7-2.12 (pile_thresholds.py), 2.13 and 2.14
(critical_angles.py --com-path, critical_angles.py), 2.15 (wet_bidisperse.py), the S_c-gradients
(threshold_gradients.py), the S_c calibration (calibrate_rupture.py) and results_table.py. Each
writes its PNG + JSON to figures/ with the setting that made it. Not included (hours on one
core): ``critical_angles.py --observation`` and ``wet_bidisperse.py --seeds 9 --offsets ...``.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import calibrate_rupture  # noqa: E402
import critical_angles  # noqa: E402
import pile_thresholds  # noqa: E402
import reporting  # noqa: E402
import results_table  # noqa: E402
import threshold_gradients  # noqa: E402
import wet_bidisperse  # noqa: E402

import wetjax  # noqa: E402
from wetjax.cli import demo  # noqa: E402

wetjax.enable_float64()

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    reporting.add_force(ap)
    args = ap.parse_args(argv)
    flag = (["--full"] if args.full else []) + (["--force"] if args.force else [])
    figures = os.path.join(ROOT, "figures")
    # every file of every script, checked before the first one computes for an hour
    reporting.RESULTS.force = args.force
    try:
        reporting.RESULTS.check([os.path.join(figures, f"{name}.{ext}") for ext in ("png", "json")
                                 for name in ("demo_pile", "pile_thresholds", "critical_angles",
                                              "critical_angles_com_path", "wet_bidisperse",
                                              "threshold_gradients", "calibrate_rupture")])
        demo(figures, quick=not args.full, force=args.force)
    except reporting.OutputExistsError as err:
        return reporting.refused("chapter2.py", err)
    for module, extra in ((pile_thresholds, []), (critical_angles, ["--com-path"]),
                          (critical_angles, []), (wet_bidisperse, []),
                          (threshold_gradients, []), (calibrate_rupture, [])):
        print(f"== {module.__name__} {' '.join(extra + flag)}", flush=True)
        code = module.main(extra + flag)
        if code:
            return code
    return results_table.main()


if __name__ == "__main__":
    sys.exit(main())
