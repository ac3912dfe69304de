"""Figs. 2.1-2.2: snapshots of a dry pile moving as a whole and a wet pile failing at its floor.

    python experiments/pile_snapshots.py          # quick: t = 4
    python experiments/pile_snapshots.py --full   # t = 10

Three isostatic layers (R = 0.5, gap 0.125), theta = 80 deg, g = 1, wet: f_LB = 1, S_c = 0.1.
The protocol is the package's default scene (``wetjax demo``); this script only names it as the
reproduction of Figs. 2.1-2.2. Writes figures/demo_pile.png and figures/demo_pile.json.
"""

import argparse
import sys

import wetjax  # noqa: E402
from wetjax.cli import demo

wetjax.enable_float64()

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--force", action="store_true", help="replace the figure of an earlier run")
    args = ap.parse_args()
    try:
        result = demo("figures", quick=not args.full, force=args.force)
    except wetjax.errors.InvalidInputError as err:
        print(f"pile_snapshots.py: error: {err}", file=sys.stderr)
        sys.exit(1)
    print(result["cases"]["wet"]["bridges_between_layers_at_end"])
    sys.exit(0)
