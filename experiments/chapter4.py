"""Chapter 4: the cosine-driven isochoric wet box (Table 4.1, eqs. 4.1-4.6).

    python experiments/chapter4.py                    # every part, quick setting
    python experiments/chapter4.py --full             # every part, thesis-like setting
    python experiments/chapter4.py --parts ensemble,dry   # some parts
    python experiments/chapter4.py --summary          # merge the parts into isochoric.json

Parts (each writes figures/isochoric_<part>.json and .png; the protocols live in
``wetjax.studies.driven_box`` and ``wetjax.studies.protocols``):

- ``ensemble``: seeds x F0 switched on from rest as one batched program: the transient
  (Figs. 4.2-4.6: Delta v_y(t), drift in the first and central bin, the rigid-body drift of the
  solid against the net drive force), Delta v_y(F0) and F_c (Figs. 4.6-4.7), the stretched-bridge
  fraction (Fig. 4.22) and the energy balance of the fluid states (App. B);
- ``dt``: the ensemble's amplitudes around F_c again at dt / 2 (the thresholds must not move);
- ``dry``: the viscoelastic dry control (eq. 4.3), Delta v_y = A F0^eta (Fig. 4.8), and the same
  at the thesis's N = 506 in L = 18 (disks of mean diameter 0.75) to test where the prefactor
  comes from; ``dry_checks`` the prefactor's other candidate causes (seeds, averaging window,
  the damping of eq. 4.3 halved and doubled);
- ``loop``: the hysteresis loop (Figs. 4.24-4.25): F0 down from a fluid state until solid, then up
  until fluid; F_s, F_f, and a longer dwell at the last fluid and last solid values;
- ``fluidization``: the down ramp's solids jumped to each F0 and ramped up in steps of several
  sizes (is F_f the solid's or the protocol's?);
- ``thesis_ramp``: the thesis's own up leg (steps 2e-4 to 9e-3, then 1e-3, dwell 1e3) from the
  same solids; ``thesis_ramp_dwell`` the same from the solids of ``freeze_dwell``;
- ``jump_dt``: those solids jumped to the thesis's melting load at several dt (the time step's
  part in F_f);
- ``freeze_dwell``: the down ramp with the thesis's dwell, and jumps of its solids;
- ``thesis_n``, ``thesis_n_more``: the down ramp and the thesis's up leg at the thesis's N = 506
  in L = 18 (disks of mean diameter 0.744); ``thesis_n_more`` adds seeds one at a time
  (``--more-seeds 3,4`` picks them; processes running different seeds share its file, e.g. one
  per core: ``--parts thesis_n_more --more-seeds 3 --force`` and ``--more-seeds 4 --force``);
- ``statics``: claim 8 by gradients, the solids loaded quasi-statically by the cosine drive
  (threshold, mechanism, implicit d ln F / d ln S_c);
- ``vibration``: does the integrator heat or cool the undamped solid, at several dt?
- ``profiles``: L = 40, solid (F0 = 1e-3) and fluid (6.6e-3): profiles along x, eq. 4.6, the
  fluid's momentum balance, viscosity against area fraction, force distributions (Figs. 4.9-4.23);
- ``viscosity``: the collapse of Fig. 4.20: the steady fluid's local viscosity at L = 40 over
  several phi and amplitudes (multiples of each phi's F_s), against rho_c - rho and T_G;
- ``sizes``: F_s L at L = 18, 24, 30 (Table 4.3, Fig. 4.28), with longer dwells and seeds, and
  the thesis's quantity, the slope of the fit F_s = a / L (with and without an intercept);
- ``locality``: the steady fluid at a fixed F0 L in two box sizes, profiles by class of local
  stress (sec. 4.5's locality argument behind F ~ 1/L);
- ``rupture``: F_s against S_c = 1e-4 .. 0.1 as one batched ramp (Fig. 4.27);
- ``phase``: F_s and F_f against phi, and the S_c = 0.05 solidification line (Fig. 4.26).

Time step: the guard (``wetjax.stability``) allows dt <= 7.1e-4 for this box (unit force on the
stiffest contact); the quick and the full setting run dt = 5e-4 and the ``dt`` part repeats the
threshold at 2.5e-4. The thesis ran 1e-4.

Files: a part refuses to replace a file of an earlier run (its JSON and PNG, the stored solids
``isochoric_solids_L<L>.npz``) unless ``--force`` is given; ``isochoric.json`` and the README
table are views regenerated from the parts' files on every run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from isochoric import dry, ensemble, loop, profiles, rupture, sizes, statics, thesis_n
from isochoric.analysis import jsonable
from isochoric.common import (
    FIGURES,
    RESULTS,
    RESUMABLE,
    SettingsError,
    load_part,
    log_line,
    part_files,
    pick_setting,
)
from isochoric.rows import readme_rows
from isochoric.summary import merge

from wetjax.io.results import OutputExistsError

# the parts, in the order --parts lists and runs them: name -> part(args, settings)
PARTS = {"ensemble": ensemble.part_ensemble, "dt": ensemble.part_dt, "dry": dry.part_dry,
         "dry_checks": dry.part_dry_checks, "loop": loop.part_loop,
         "fluidization": loop.part_fluidization, "thesis_ramp": loop.part_thesis_ramp,
         "jump_dt": loop.part_jump_dt, "freeze_dwell": loop.part_freeze_dwell,
         "thesis_ramp_dwell": loop.part_thesis_ramp_dwell, "thesis_n": thesis_n.part_thesis_n,
         "thesis_n_more": thesis_n.part_thesis_n_more, "energy": ensemble.part_energy,
         "statics": statics.part_statics, "vibration": statics.part_vibration,
         "profiles": profiles.part_profiles, "viscosity": profiles.part_viscosity,
         "sizes": sizes.part_sizes, "locality": sizes.part_locality,
         "rupture": rupture.part_rupture, "rupture_dwell": rupture.part_rupture_dwell,
         "rupture_dwell_thesis": rupture.part_rupture_dwell_thesis, "phase": rupture.part_phase}


def summary(args) -> dict:
    """Merge the parts' JSON into figures/isochoric.json (the issue's keys) and the README."""
    parts = {p: load_part(args.out, p) for p in PARTS}
    out = merge(parts, args.full)
    rows = readme_rows(out, parts)
    out["readme_rows"] = rows
    if args.readme:
        from reporting import replace_readme_block

        head = ("| claim | thesis | ours | deviation | command (setting, wall time on this "
                "machine, one core) |\n|---|---|---|---|---|")
        # the quick and the full setting each have their block (the full one: only the parts
        # run in it); the README's summary shows a claim's full row where it has one
        body = (head + "\n" + "\n".join(rows) if rows else
                f"No part has been run in the {args.setting} setting yet.")
        replace_readme_block("chapter4-table" + ("-full" if args.full else ""), body,
                             title="The driven wet box (chapter 4)")
    path = os.path.join(args.out, "isochoric.json")
    os.makedirs(args.out, exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(out, f, indent=1, default=jsonable)
    os.replace(path + ".tmp", path)
    log_line("wrote", path)
    return out


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a comma-separated list of seeds: {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"seeds must be integers >= 0, got {text!r}")
    return seeds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--tiny", action="store_true",
                    help="a smoke test of the parts (tiny box, short times; writes to --out)")
    ap.add_argument("--out", default=FIGURES, help="folder for the JSON and PNG files")
    ap.add_argument("--parts", default=",".join(PARTS))
    ap.add_argument("--summary", action="store_true", help="only merge the parts' JSON")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--resume", action="store_true",
                    help="continue a stopped part (statics, jump_dt) from its JSON, keeping "
                    "what it measured")
    ap.add_argument("--force", action="store_true",
                    help="replace the parts' files (JSON, PNG, stored solids) of an earlier run")
    ap.add_argument("--more-seeds", type=_seed_list, default=None,
                    help="thesis_n_more: the seed numbers to run, e.g. 3,4 (default: the "
                    "setting's); processes running different seeds share one file")
    ap.add_argument("--readme", action="store_true",
                    help="write the claims tables into docs/results/ (with --summary)")
    args = ap.parse_args(argv)
    try:
        args.setting, s = pick_setting(args)
    except SettingsError as err:
        ap.error(str(err))
    RESULTS.force = args.force
    RESULTS.written.clear()  # each call one command, as a process of its own would be
    if args.more_seeds and min(args.more_seeds) < s["thesis_n_seeds"]:  # before any part runs
        ap.error(f"--more-seeds: seeds below {s['thesis_n_seeds']} are thesis_n's")
    try:
        if not args.summary:
            check_parts(ap, args)
            for part in args.parts.split(","):
                log_line(f"part {part} ({args.setting})")
                PARTS[part](args, s)
        summary(args)
    except OutputExistsError as err:
        print(f"chapter4.py: error: {err}", file=sys.stderr)
        return 1
    return 0


def check_parts(ap, args) -> None:
    """Every part named exists, may resume if asked to, and (unless resumed) would write no
    file an earlier run left: refused before anything runs."""
    for part in args.parts.split(","):
        if part not in PARTS:
            ap.error(f"unknown part {part!r}; choose from {', '.join(PARTS)}")
    for part in args.parts.split(","):
        if args.resume and part not in RESUMABLE:
            ap.error(f"--resume: part {part} cannot resume (only {', '.join(RESUMABLE)})")
        if not (args.resume and part in RESUMABLE):
            RESULTS.check(part_files(args.out, part))


if __name__ == "__main__":
    sys.exit(main())
