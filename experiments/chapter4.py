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
import fcntl
import json
import math
import os
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import wetjax as wj  # noqa: E402

wj.enable_float64()
from wetjax import driven_box as box  # noqa: E402
from wetjax import protocols  # noqa: E402
from wetjax.io.results import OutputExistsError, ResultFiles  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIGURES = os.path.join(ROOT, "figures")
RESULTS = ResultFiles()  # main() sets --force
PARTS = ("ensemble", "dt", "dry", "dry_checks", "loop", "fluidization", "thesis_ramp", "jump_dt",
         "freeze_dwell", "thesis_ramp_dwell", "thesis_n", "thesis_n_more", "energy", "statics",
         "vibration", "profiles", "viscosity", "sizes", "locality", "rupture", "rupture_dwell",
         "rupture_dwell_thesis", "phase")

# Thesis values (chapter 4 and thesis-results.md) the parts compare with.
THESIS = {"F_c": 8.75e-3, "F_s": 8.1e-3, "F_s_error": 0.1e-3, "F_f": 1.25e-2,
          "F_f_error": 0.05e-2, "F_f_over_F_s": 1.54, "dry_prefactor": 9.24,
          "dry_exponent": 0.64, "xi": 0.74, "xi_error": 0.03, "FsL_070": 0.148,
          "FsL_082": 0.46, "energy_balance": 5.4e-4,
          "stretched_fluid": 0.38, "stretched_solid": 0.24, "bridges_solid": 4.0}

SETTINGS = {
    "quick": {
        "phi": 0.70, "L": 18.0, "dt": 5e-4, "prep_dt": 5e-4, "seeds": 2,
        "ensemble_amplitudes": [4.5e-3, 6.5e-3, 8e-3, 8.5e-3, 9e-3, 9.5e-3, 1.05e-2, 1.3e-2,
                                1.8e-2],
        "ensemble_duration": 300.0, "ensemble_late": 150.0, "window": 5.0,
        "dt_amplitudes": [8e-3, 8.5e-3, 9e-3, 9.5e-3], "dt_seeds": 2,
        "dry_amplitudes": [1e-5, 1e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0],
        "dry_duration": 200.0, "dry_late": 100.0, "dry_seeds": 1,
        "dry_thesis_n_amplitudes": [1e-3, 1e-2],
        "dry_check_amplitudes": [1e-2, 1e-1], "dry_check_seeds": [1, 2],
        "dry_check_dampings": [0.5, 2.0], "dry_check_long": [600.0, 400.0],
        "loop_seeds": 1, "loop_fluidize": 1.3e-2, "loop_fluidize_time": 100.0,
        "loop_start": 8.8e-3, "loop_down_step": 2e-4, "loop_lowest": 5.0e-3,
        "loop_up_step": 5e-4, "loop_dwell": 250.0, "loop_check_dwell": 750.0,
        "fluidization_seeds": 2,
        "jumps": [9e-3, 1e-2, 1.1e-2, 1.2e-2, 1.3e-2, 1.4e-2, 1.5e-2, 1.75e-2, 2e-2, 2.5e-2],
        "jump_dwell": 250.0, "step_sizes": [1e-3, 3e-3], "step_plateaus": 12,
        "step_seeds": 1,
        "thesis_ramp_seeds": 1, "thesis_ramp_dwell": 1000.0, "thesis_ramp_top": 3e-2,
        "jump_dt_amplitudes": [1.3e-2], "jump_dt_dts": [5e-4, 1e-4], "jump_dt_dwell": 1000.0,
        "freeze_dwell": 1000.0, "freeze_dwell_seeds": 1, "freeze_dwell_jumps": [1.3e-2, 1.5e-2],
        "freeze_dwell_jump_dwell": 1000.0, "thesis_n_seeds": 1, "thesis_n_more_seeds": 4,
        "thesis_n_dwell": 1000.0,
        "thesis_n_lowest": 3e-3,
        "energy_amplitudes": [1.3e-2, 1.8e-2], "energy_seeds": 2, "energy_duration": 3000.0,
        "energy_from": 500.0,
        "statics_seeds": 2, "statics_rupture_separations": [0.007, 0.01, 0.014],
        "statics_L": 12.0,
        "statics_growth": 1.1, "vibration_dts": [5e-4, 2.5e-4, 1e-4], "vibration_time": 50.0,
        "profiles_L": 40.0, "profiles_amplitudes": [1e-3, 6.6e-3], "profiles_duration": 600.0,
        "profiles_window": 150.0,
        "viscosity_L": 40.0, "viscosity_fractions": [0.62, 0.66, 0.70, 0.74, 0.78],
        "viscosity_multiples": [2.0, 3.0], "viscosity_duration": 600.0, "viscosity_window": 150.0,
        "locality_sizes": [18.0, 30.0], "locality_FL": [0.2, 0.3], "locality_duration": 600.0,
        "locality_window": 150.0,
        "sizes": [18.0, 24.0, 30.0], "sizes_dwell": 200.0, "sizes_factor": 0.92,
        "sizes_dwell_checks": [[24.0, 400.0, 1.3], [30.0, 1000.0, 1.3], [24.0, 1000.0, 1.3],
                               [30.0, 2000.0, 1.3], [30.0, 1000.0, 1.3, 1],
                               [18.0, 1000.0, 1.3], [18.0, 1000.0, 1.3, 1],
                               [24.0, 1000.0, 1.3, 1]],
        "rupture_separations": [1e-4, 1e-3, 1e-2, 1e-1], "rupture_dwell": 150.0,
        "rupture_factor": 0.9, "rupture_check_dwell": 450.0, "rupture_check_start": 1.5,
        "rupture_thesis_dwell": 1000.0,
        "phase_fractions": [0.60, 0.70, 0.80], "phase_L": 12.0, "phase_dwell": 200.0,
        "phase_factor": 0.88, "phase_wide_rupture": 0.05, "phase_up_plateaus": 15,
    },
    # a smoke test of every part (small box, short times): not physics
    "tiny": {
        "phi": 0.70, "L": 8.0, "dt": 5e-4, "prep_dt": 5e-4, "seeds": 1,
        "ensemble_amplitudes": [2e-3, 5e-2], "ensemble_duration": 30.0, "ensemble_late": 25.0,
        "window": 1.0, "dt_amplitudes": [2e-3, 5e-2], "dt_seeds": 1,
        "dry_amplitudes": [1e-3, 1e-2, 1e-1], "dry_duration": 10.0, "dry_late": 5.0,
        "dry_seeds": 1, "dry_thesis_n_amplitudes": [1e-2],
        "dry_check_amplitudes": [1e-1], "dry_check_seeds": [1],
        "dry_check_dampings": [0.5], "dry_check_long": [20.0, 10.0],
        "loop_seeds": 1, "loop_fluidize": 5e-2, "loop_fluidize_time": 10.0,
        "loop_start": 4e-2, "loop_down_step": 1.3e-2, "loop_lowest": 1e-3,
        "loop_up_step": 2e-2, "loop_dwell": 10.0, "loop_check_dwell": 10.0,
        "fluidization_seeds": 1, "jumps": [1e-3, 0.2], "jump_dwell": 10.0,
        "step_sizes": [0.1], "step_plateaus": 2, "step_seeds": 1,
        "thesis_ramp_seeds": 1, "thesis_ramp_dwell": 10.0, "thesis_ramp_top": 3e-2,
        "jump_dt_amplitudes": [0.2], "jump_dt_dts": [2.5e-4], "jump_dt_dwell": 5.0,
        "freeze_dwell": 20.0, "freeze_dwell_seeds": 1, "freeze_dwell_jumps": [0.2],
        "freeze_dwell_jump_dwell": 5.0, "thesis_n_seeds": 1, "thesis_n_more_seeds": 2,
        "thesis_n_dwell": 10.0,
        "thesis_n_lowest": 1e-3,
        "energy_amplitudes": [5e-2], "energy_seeds": 1, "energy_duration": 20.0,
        "energy_from": 5.0,
        "statics_seeds": 1, "statics_rupture_separations": [0.01], "statics_growth": 1.5,
        "statics_L": 8.0,
        "vibration_dts": [5e-4, 2.5e-4], "vibration_time": 2.0,
        "profiles_L": 8.0, "profiles_amplitudes": [1e-3, 5e-2], "profiles_duration": 10.0,
        "profiles_window": 5.0,
        "viscosity_L": 8.0, "viscosity_fractions": [0.70], "viscosity_multiples": [3.0, 6.0],
        "viscosity_duration": 10.0, "viscosity_window": 5.0,
        "locality_sizes": [6.0, 8.0], "locality_FL": [0.5], "locality_duration": 10.0,
        "locality_window": 5.0,
        "sizes": [10.0], "sizes_dwell": 10.0, "sizes_factor": 0.5,
        "sizes_dwell_checks": [[10.0, 20.0, 1.3]],
        "rupture_separations": [1e-3, 1e-2, 1e-1], "rupture_dwell": 10.0,
        "rupture_factor": 0.5, "rupture_check_dwell": 20.0, "rupture_check_start": 1.3,
        "rupture_thesis_dwell": 40.0,
        "phase_fractions": [0.65], "phase_L": 8.0, "phase_dwell": 10.0, "phase_factor": 0.5,
        "phase_wide_rupture": 0.05, "phase_up_plateaus": 3,
    },
    "full": {
        "phi": 0.70, "L": 18.0, "dt": 5e-4, "prep_dt": 2e-4, "seeds": 5,
        "ensemble_amplitudes": [4.5e-3, 6e-3, 7e-3, 7.5e-3, 8e-3, 8.25e-3, 8.5e-3, 8.75e-3,
                                9e-3, 9.5e-3, 1e-2, 1.1e-2, 1.3e-2, 1.8e-2],
        "ensemble_duration": 900.0, "ensemble_late": 500.0, "window": 5.0,
        "dt_amplitudes": [8e-3, 8.25e-3, 8.5e-3, 8.75e-3, 9e-3, 9.5e-3], "dt_seeds": 5,
        "dry_amplitudes": list(np.logspace(-5, 0, 16)),
        "dry_duration": 900.0, "dry_late": 500.0, "dry_seeds": 3,
        "dry_thesis_n_amplitudes": [1e-4, 1e-3, 1e-2, 1e-1],
        "dry_check_amplitudes": [1e-3, 1e-2, 1e-1, 1.0], "dry_check_seeds": [3, 4, 5],
        "dry_check_dampings": [0.25, 0.5, 2.0], "dry_check_long": [3000.0, 2000.0],
        "loop_seeds": 3, "loop_fluidize": 1.3e-2, "loop_fluidize_time": 400.0,
        "loop_start": 8.8e-3, "loop_down_step": 2e-4, "loop_lowest": 5.0e-3,
        "loop_up_step": 2e-4, "loop_dwell": 1000.0, "loop_check_dwell": 3000.0,
        "fluidization_seeds": 5,
        "jumps": [9e-3, 1e-2, 1.1e-2, 1.2e-2, 1.3e-2, 1.4e-2, 1.5e-2, 1.75e-2, 2e-2, 2.5e-2,
                  3e-2], "jump_dwell": 1000.0, "step_sizes": [2e-4, 5e-4, 1e-3, 3e-3],
        "step_plateaus": 60, "step_seeds": 3,
        "thesis_ramp_seeds": 5, "thesis_ramp_dwell": 1000.0, "thesis_ramp_top": 3e-2,
        "jump_dt_amplitudes": [1.3e-2, 1.5e-2], "jump_dt_dts": [5e-4, 2.5e-4, 1e-4],
        "jump_dt_dwell": 1000.0,
        "freeze_dwell": 3000.0, "freeze_dwell_seeds": 3, "freeze_dwell_jumps": [1.3e-2, 1.5e-2],
        "freeze_dwell_jump_dwell": 1000.0, "thesis_n_seeds": 3, "thesis_n_more_seeds": 2,
        "thesis_n_dwell": 1000.0,
        "thesis_n_lowest": 3e-3,
        "energy_amplitudes": [1.1e-2, 1.3e-2, 1.8e-2, 2.5e-2], "energy_seeds": 3,
        "energy_duration": 2e4, "energy_from": 1000.0,
        "statics_seeds": 5, "statics_L": 18.0,
        "statics_rupture_separations": [0.005, 0.007, 0.0085, 0.01, 0.012, 0.014, 0.02],
        "statics_growth": 1.05, "vibration_dts": [5e-4, 2.5e-4, 1e-4, 5e-5],
        "vibration_time": 500.0,
        "profiles_L": 40.0, "profiles_amplitudes": [1e-3, 6.6e-3], "profiles_duration": 3000.0,
        "profiles_window": 1000.0,
        "viscosity_L": 40.0, "viscosity_fractions": [0.62, 0.66, 0.70, 0.74, 0.78, 0.82],
        "viscosity_multiples": [1.5, 2.0, 3.0], "viscosity_duration": 3000.0,
        "viscosity_window": 1000.0,
        "locality_sizes": [18.0, 24.0, 30.0], "locality_FL": [0.2, 0.3, 0.4],
        "locality_duration": 3000.0, "locality_window": 1000.0,
        "sizes": [18.0, 24.0, 30.0], "sizes_dwell": 1000.0, "sizes_factor": 0.97,
        "sizes_dwell_checks": [[30.0, 3000.0, 1.3]],
        "rupture_separations": [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1],
        "rupture_dwell": 1000.0, "rupture_factor": 0.95, "rupture_check_dwell": 3000.0,
        "rupture_check_start": 1.2, "rupture_thesis_dwell": 1000.0,
        "phase_fractions": [0.525, 0.60, 0.65, 0.70, 0.75, 0.80, 0.84], "phase_L": 18.0,
        "phase_dwell": 1000.0, "phase_factor": 0.95, "phase_wide_rupture": 0.05,
        "phase_up_plateaus": 40,
    },
}


def _log(*args) -> None:
    print(time.strftime("%H:%M:%S"), *args, flush=True)


def _setting(args) -> tuple[str, dict]:
    name = "full" if args.full else ("tiny" if args.tiny else "quick")
    return name, SETTINGS[name]


def _command(args, part: str) -> str:
    return "python experiments/chapter4.py --parts " + part + (" --full" if args.full else
                                                                "")


def _write(part: str, out: dict, fig=None) -> None:
    path = RESULTS.write_json(_part_files(part)[0], out, default=_jsonable)
    if fig is not None:
        RESULTS.save_figure(fig, _part_files(part)[1], dpi=110)
        plt.close(fig)
    _log("wrote", path)


def _part_files(part: str) -> tuple[str, str]:
    return (os.path.join(FIGURES, f"isochoric_{part}.json"),
            os.path.join(FIGURES, f"isochoric_{part}.png"))


def _finish(part: str, out: dict, t0: float, plot) -> dict:
    """The last write of a part that wrote as it went: its wall time and its figure."""
    out["wall_s"] = time.time() - t0
    _write(part, out, plot(out))
    return out


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, box.Bracket):
        return {"low": x.low, "high": x.high, "value": x.value, "error": x.error}
    raise TypeError(type(x))


def _prepare(s: dict, seeds, *, width=None, phi=None, rupture_separation=0.01) -> list:
    out = []
    for seed in seeds:
        t0 = time.time()
        p = protocols.isochoric_box(phi or s["phi"], width or s["L"], seed=seed,
                                    dt=s["prep_dt"], rupture_separation=rupture_separation)
        _log(f"prepared seed {seed}: N = {p.n}, phi = {p.area_fraction:.4f}, "
             f"max overlap {p.max_overlap:.2g}, max speed {p.max_speed:.2g}, t = "
             f"{float(p.state.time):g} ({time.time() - t0:.0f} s)")
        out.append(p)
    return out


def _base(s: dict, p) -> dict:
    return {"phi": p.area_fraction, "L": float(p.scene.boundary.width), "N": p.n, "dt": s["dt"],
            "prep_dt": s["prep_dt"]}


def _brackets(brackets) -> list:
    return [None if b is None else _jsonable(b) for b in brackets]


def _as_bracket(b) -> dict | None:
    """A bracket read back from JSON: {low, high, value, error} (a bare [low, high] pair, as
    a NamedTuple serialises, is accepted)."""
    if b is None or isinstance(b, dict):
        return b
    return _jsonable(box.Bracket(float(b[0]), float(b[1])))


# ---------------------------------------------------------------------------------------------
def part_ensemble(args, s, dt=None, amplitudes=None, seeds=None, name="ensemble") -> dict:
    dt = dt or s["dt"]
    amplitudes = amplitudes or s["ensemble_amplitudes"]
    prepared = _prepare(s, range(seeds or s["seeds"]))
    t2 = float(prepared[0].state.time)
    average = box.box_average(dt, s["window"], quantities=(*box.SCALARS, "profile_velocity"))
    record = wj.Record(("total_energy", "energy_injected", "energy_dissipated"),
                       every=box.steps_for(s["window"], dt))
    t0 = time.time()
    ens = box.drive_ensemble(prepared, amplitudes, s["ensemble_duration"], average,
                             t_from=t2 + s["ensemble_duration"] - s["ensemble_late"],
                             params=prepared[0].params.replace(dt=dt), record=record,
                             progress=args.progress)
    wall = time.time() - t0
    _log(f"{name}: {len(ens.amplitude)} replicas x {s['ensemble_duration']:g} in {wall:.0f} s")
    a = ens.averages
    out = {**_base(s, prepared[0]), "dt": dt, "setting": args.setting,
           "command": _command(args, name), "wall_s": wall, "seeds": len(prepared),
           "t_drive_on": t2,
           "late_from": ens.t_from, "amplitude": ens.amplitude, "seed": ens.seed,
           "delta_vy": ens.delta_vy, "delta_vy_error": ens.delta_vy_error, "fluid": ens.fluid,
           "criterion": box.CRITERION._asdict()}
    try:
        out["F_c"] = _jsonable(box.solidification_bracket(ens.amplitude, ens.fluid))
    except wj.InvalidInputError as err:
        out["F_c"] = None
        out["F_c_note"] = str(err)
    late = {q: box.late_mean(a, q, ens.t_from) for q in
            ("bridges_per_disk", "stretched_bridge_fraction", "rupture_rate", "power_injected",
             "power_dissipated", "kinetic_energy")}
    for q, m in late.items():
        out[q] = m.mean
        out[q + "_error"] = m.error
    # energy balance of the fluid states (App. B): the power books, and the integration residual
    fl = ens.fluid
    p_in, p_out = late["power_injected"], late["power_dissipated"]
    mismatch = (p_in.mean - p_out.mean) / p_in.mean
    out["power_mismatch"] = mismatch
    out["power_mismatch_error"] = np.hypot(p_in.error, p_out.error) / np.abs(p_in.mean)
    out["books_residual"] = box.books_residual(ens.records, ens.t_from)
    if fl.any():
        out["energy_balance"] = {
            "power_mismatch_fluid_median": float(np.median(np.abs(mismatch[fl]))),
            "power_mismatch_fluid_max": float(np.max(np.abs(mismatch[fl]))),
            "books_residual_fluid_max": float(np.max(np.asarray(out["books_residual"])[fl])),
            "replicas": int(fl.sum())}
    # transient (Figs. 4.2-4.6): per window, Delta v_y and the drift in the first bin (x = 0)
    # and the central bin (x = L/2); the solid's rigid-body drift against the drive's net force
    mid = 0.5 * (a.time_start[0] + a.time_end[0])
    prof = a.mean["profile_velocity"][..., 1]  # (replicas, windows, bins)
    nb = prof.shape[-1]
    out["transient"] = {"time": mid, "delta_vy": a.mean["delta_vy"],
                        "first_bin_vy": prof[..., 0], "central_bin_vy": prof[..., nb // 2],
                        "com_vy": a.mean["center_of_mass_velocity"][..., 1],
                        "body_acceleration_y": a.mean["body_acceleration"][..., 1]}
    out["rigid_body"] = _rigid_body(out)
    out["relaxation_time"] = _relaxation_times(mid, a.mean["delta_vy"], ens.fluid, t2)
    fit = _cubic_branch(ens)
    if fit:
        out["fluid_branch_fit"] = fit
    _write(name, out, _plot_ensemble(out))
    return out


def _rigid_body(out: dict) -> dict:
    """Section 4.2.1: a finite solid drifts as a rigid body, pushed by the imbalance of the drive.
    Per solid replica over the late windows: the centre-of-mass drift at the end, the largest
    late mean of drift in the first bin - drift in the central bin (Delta v_y; single 5-unit
    windows fluctuate by ~0.1: the undamped solid keeps vibrating), and the slope of
    the centre-of-mass velocity over the mean net drive force per mass (1 by momentum
    conservation in any state: a check of the books, not of rigidity)."""
    tr = out["transient"]
    t = np.asarray(tr["time"])
    late = t >= out["late_from"]
    solid = ~np.asarray(out["fluid"], bool)
    com = np.asarray(tr["com_vy"])[:, late]
    acc = np.asarray(tr["body_acceleration_y"])[:, late]
    dv = (np.asarray(tr["first_bin_vy"]) - np.asarray(tr["central_bin_vy"]))[:, late]
    slope = np.polyfit(t[late], com.T, 1)[0]
    rows = [{"replica": int(k), "com_vy_end": float(com[k, -1]),
             "mean_bin_difference": float(dv[k].mean()),
             "window_std_bin_difference": float(dv[k].std()),
             "momentum_ratio": float(slope[k] / acc[k].mean())}
            for k in np.nonzero(solid)[0]]
    return {"solid_replicas": rows}


def _relaxation_times(t, dvy, fluid, t2) -> list:
    """Per solid replica the time after switch-on at which |Delta v_y| last exceeds the
    criterion's threshold (the thesis's Delta t_relax of Fig. 4.6); None for fluid ones."""
    out = []
    for k in range(dvy.shape[0]):
        if fluid[k]:
            out.append(None)
            continue
        above = np.nonzero(np.abs(dvy[k]) > box.CRITERION.threshold)[0]
        out.append(float(t[above[-1]] - t2) if above.size else 0.0)
    return out


def _cubic_branch(ens) -> dict | None:
    """The thesis's inverse fit F0 = C0 + C1 dv + C2 dv^2 + C3 dv^3 of the fluid branch; its
    minimum over the branch's range is the solidification point of the fit."""
    fl = ens.fluid
    if fl.sum() < 5:
        return None
    dv, f = ens.delta_vy[fl], ens.amplitude[fl]
    c = np.polyfit(dv, f, 3)
    grid = np.linspace(0, dv.max(), 2001)
    fit = np.polyval(c, grid)
    k = int(np.argmin(fit))
    return {"coefficients_C3_to_C0": c, "F_min": float(fit[k]), "delta_vy_at_F_min":
            float(grid[k]), "points": int(fl.sum())}


def _plot_ensemble(out) -> plt.Figure:
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    tr = out["transient"]
    amp = np.asarray(out["amplitude"])
    for k in range(len(amp)):
        c = "tab:red" if out["fluid"][k] else "tab:blue"
        if out["seed"][k] == 0:
            ax[0].plot(tr["time"], tr["delta_vy"][k], color=c, lw=0.8, alpha=0.7)
    ax[0].axhline(box.CRITERION.threshold, color="k", ls=":")
    ax[0].set(xlabel="t", ylabel="Delta v_y (window means)",
              title="switch-on at t2 (red: fluid at the end; seed 0)")
    k = int(np.argmin(np.abs(amp - 8e-3)))
    ax[1].plot(tr["time"], tr["first_bin_vy"][k], label=f"first bin, F0 = {amp[k]:g}")
    ax[1].plot(tr["time"], tr["central_bin_vy"][k], label="central bin")
    ax[1].plot(tr["time"], tr["com_vy"][k], "k--", label="centre of mass")
    ax[1].set(xlabel="t", ylabel="drift v_y", title="Figs. 4.2/4.4: drift in two bins")
    ax[1].legend(fontsize=8)
    dv, err = np.asarray(out["delta_vy"]), np.asarray(out["delta_vy_error"])
    fl = np.asarray(out["fluid"], bool)
    ax[2].errorbar(amp[fl], dv[fl], err[fl], fmt="o", color="tab:red", label="fluid")
    ax[2].errorbar(amp[~fl], dv[~fl], err[~fl], fmt="s", color="tab:blue", label="solid")
    ax[2].axvline(THESIS["F_c"], color="k", ls=":", label="thesis F_c")
    if out.get("F_c"):
        fc = out["F_c"]
        ax[2].axvspan(fc.low if isinstance(fc, box.Bracket) else fc["low"],
                      fc.high if isinstance(fc, box.Bracket) else fc["high"], color="0.85")
    ax[2].set(xlabel="F0", ylabel="late Delta v_y", title="Fig. 4.7")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
def part_dt(args, s) -> dict:
    half = s["dt"] / 2
    return part_ensemble(args, s, dt=half, amplitudes=s["dt_amplitudes"], seeds=s["dt_seeds"],
                         name="dt")


# ---------------------------------------------------------------------------------------------
def _dry_run(args, s, prepared, amplitudes, duration, late, damping: float = 1.0):
    width = float(prepared[0].scene.boundary.width)
    scene = box.dry_scene(width)
    params = wj.Params(dt=s["dt"], stiffness=1e3, damping=damping, drive_amplitude=0.0)
    states = box.dry_states(prepared, scene, params, len(amplitudes))
    t2 = float(prepared[0].state.time)
    states = states.replace(time=states.time + t2)
    amp = np.tile(np.asarray(amplitudes, float), len(prepared))
    average = box.box_average(s["dt"], s["window"], quantities=box.DRY_SCALARS)
    steps = box.steps_for(duration, s["dt"], average.window)
    t0 = time.time()
    res = wj.run(scene, states, params.replace(drive_amplitude=amp), steps, average=average,
                 chunk_steps=20_000, progress=args.progress)
    wall = time.time() - t0
    lm = box.late_mean(res.averages, "delta_vy", t2 + duration - late)
    p_in = box.late_mean(res.averages, "power_injected", t2 + duration - late)
    p_out = box.late_mean(res.averages, "power_dissipated", t2 + duration - late)
    return amp, lm, p_in, p_out, wall


def part_dry(args, s) -> dict:
    prepared = _prepare(s, range(s["dry_seeds"]))
    amp, lm, p_in, p_out, wall = _dry_run(args, s, prepared, s["dry_amplitudes"],
                                          s["dry_duration"], s["dry_late"])
    _log(f"dry: {len(amp)} replicas in {wall:.0f} s")
    out = {**_base(s, prepared[0]), "setting": args.setting, "command": _command(args, "dry"),
           "wall_s": wall, "amplitude": amp, "delta_vy": lm.mean, "delta_vy_error": lm.error,
           "power_injected": p_in.mean, "power_dissipated": p_out.mean,
           "thesis": {"prefactor": 9.24, "exponent": 0.64},
           "ratio_to_thesis_law": np.abs(lm.mean) / (9.24 * amp**0.64)}
    _dry_fit(out)
    # the thesis's N = 506 in L = 18 at phi = 0.70: disks of mean diameter sqrt(282/506) = 0.75
    n_th = 506 * (s["L"] / 18.0) ** 2  # the thesis's number density (506 at L = 18)
    scale = math.sqrt(prepared[0].n / n_th)
    big = protocols.isochoric_box(s["phi"], s["L"] / scale, seed=0, dt=s["prep_dt"])
    shrunk = [_scaled(big, scale)]
    amp2, lm2, _, _, wall2 = _dry_run(args, s, shrunk, s["dry_thesis_n_amplitudes"],
                                      s["dry_duration"], s["dry_late"])
    out["thesis_N"] = {"N": big.n, "L": s["L"], "mean_diameter": scale, "amplitude": amp2,
                       "delta_vy": lm2.mean, "delta_vy_error": lm2.error, "wall_s": wall2,
                       "ratio_to_thesis_law": np.abs(lm2.mean) / (9.24 * amp2**0.64)}
    # the same N with unit disks: the box of that N at phi = 0.70 (L = 24.1)
    amp3, lm3, _, _, wall3 = _dry_run(args, s, [big], s["dry_thesis_n_amplitudes"],
                                      s["dry_duration"], s["dry_late"])
    out["thesis_N_unit_disks"] = {
        "N": big.n, "L": float(big.scene.boundary.width), "mean_diameter": 1.0,
        "amplitude": amp3, "delta_vy": lm3.mean, "delta_vy_error": lm3.error, "wall_s": wall3,
        "ratio_to_thesis_law": np.abs(lm3.mean) / (9.24 * amp3**0.64)}
    _write("dry", out, _plot_dry(out))
    return out


def part_dry_checks(args, s) -> dict:
    """Why is the dry prefactor not the thesis's 9.24? The causes the issue names, each measured
    at the steady amplitudes ``dry_check_amplitudes`` against seed 0 run here by the dry part's
    protocol: other seeds (the packing), a longer run and averaging window (steadiness), and the
    damping coefficient of eq. 4.3 scaled (its definition: a sum of diameters instead of radii
    halves it). The damping's log-slope says how much the definition would have to differ to
    give the thesis's prefactor."""
    t0 = time.time()
    amps = list(s["dry_check_amplitudes"])
    duration, late = s["dry_duration"], s["dry_late"]
    out = {"setting": args.setting, "command": _command(args, "dry_checks"), "dt": s["dt"],
           "amplitude": amps, "duration": duration, "late": late, "cases": []}
    seeds = [0] + list(s["dry_check_seeds"])
    prepared = _prepare(s, seeds)
    out.update(_base(s, prepared[0]))

    def case(label, kind, value, p, run_duration, run_late, damping=1.0):
        amp, lm, p_in, p_out, wall = _dry_run(args, s, [p], amps, run_duration, run_late,
                                              damping=damping)
        entry = {"label": label, "kind": kind, "value": value, "duration": run_duration,
                 "late": run_late, "damping": damping, "delta_vy": lm.mean,
                 "delta_vy_error": lm.error, "power_injected": p_in.mean,
                 "power_dissipated": p_out.mean, "wall_s": wall,
                 "ratio_to_thesis_law": np.abs(lm.mean) / (9.24 * amp**0.64)}
        out["cases"].append(entry)
        _log(f"dry check {label}: Delta v_y {np.round(lm.mean, 4).tolist()}")
        _write("dry_checks", out)

    case("seed 0", "seed", 0, prepared[0], duration, late)
    for seed, p in zip(seeds[1:], prepared[1:], strict=True):
        case(f"seed {seed}", "seed", seed, p, duration, late)
    long_duration, long_late = s["dry_check_long"]
    case(f"seed 0, run {long_duration:g}, late {long_late:g}", "window", long_duration,
         prepared[0], long_duration, long_late)
    for damping in s["dry_check_dampings"]:
        case(f"seed 0, damping {damping:g}", "damping", damping, prepared[0], duration, late,
             damping=damping)
    out["analysis"] = _dry_checks_analysis(out)
    return _finish("dry_checks", out, t0, _plot_dry_checks)


def _dry_checks_analysis(out: dict) -> dict:
    """Per case, Delta v_y over seed 0's (mean over the amplitudes); the seeds' spread of the
    prefactor; the log-slope of Delta v_y in the damping and the damping factor it would take
    to reach 9.24 from seed 0's prefactor."""
    cases = out["cases"]
    base = np.abs(np.asarray(cases[0]["delta_vy"], float))
    amp = np.asarray(out["amplitude"], float)
    res = {"over_seed_0": {c["label"]: float(np.mean(np.abs(np.asarray(c["delta_vy"])) / base))
                           for c in cases[1:]}}
    seeds = [c for c in cases if c["kind"] == "seed"]
    # each seed's prefactor at the thesis's exponent (mean over the amplitudes)
    pref = np.array([np.mean(np.abs(np.asarray(c["delta_vy"])) / amp**0.64) for c in seeds])
    res["prefactor_by_seed"] = pref.tolist()
    res["prefactor_seed_mean"] = float(pref.mean())
    res["prefactor_seed_error"] = float(pref.std(ddof=1) / np.sqrt(len(pref))) \
        if len(pref) > 1 else None
    damp = [c for c in cases if c["kind"] == "damping"]
    if damp:
        x = np.log([1.0] + [c["value"] for c in damp])
        y = np.log([float(np.mean(base / amp**0.64))]
                   + [float(np.mean(np.abs(np.asarray(c["delta_vy"])) / amp**0.64))
                      for c in damp])
        slope = float(np.polyfit(x, y, 1)[0])
        res["damping_log_slope"] = slope
        # Delta v_y ~ damping^slope: the factor that takes seed 0's prefactor to 9.24
        res["damping_for_thesis_prefactor"] = float(
            (9.24 / np.exp(y[0])) ** (1.0 / slope)) if slope != 0 else None
    return res


def _plot_dry_checks(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 4))
    amp = np.asarray(out["amplitude"], float)
    for k, c in enumerate(out["cases"]):
        ax.errorbar(amp * (1 + 0.03 * k), np.abs(np.asarray(c["delta_vy"], float)),
                    np.asarray(c["delta_vy_error"], float), fmt="o", label=c["label"])
    grid = np.logspace(np.log10(amp.min()) - 0.2, np.log10(amp.max()) + 0.2, 20)
    ax.plot(grid, 9.24 * grid**0.64, "k:", label="thesis 9.24 F0^0.64")
    ax.set(xscale="log", yscale="log", xlabel="F0", ylabel="Delta v_y",
           title=f"Dry control: seeds, window, damping (N = {out.get('N', '?')})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


STEADY_POWER = 0.1


def _dry_fit(out: dict) -> None:
    """Fit eq. 4.4 over the steady points only: injected and dissipated power agree within
    STEADY_POWER (relative) over the late windows. Below F0 ~ 1e-3 the quick runs are not
    steady: the disks of a packing below jamming accelerate freely until they collide, and the
    damping of eq. 4.3 acts only on overlapping pairs."""
    amp = np.asarray(out["amplitude"], float)
    p_in, p_out = (np.asarray(out[k], float) for k in ("power_injected", "power_dissipated"))
    steady = np.abs(p_in - p_out) <= STEADY_POWER * np.abs(p_in)
    out["steady"] = steady
    out["steady_criterion"] = f"|P_in - P_out| <= {STEADY_POWER} P_in over the late windows"
    dv, err = np.abs(np.asarray(out["delta_vy"])), np.asarray(out["delta_vy_error"])
    out["fit"] = box.power_law(amp[steady], dv[steady], err[steady])._asdict()


def _scaled(prepared, scale: float, wet: bool = False):
    """A prepared box with every length multiplied by ``scale`` (mass ~ scale^2): the same
    packing with smaller disks in the thesis's L. Dry (``box.dry_scene``, no bridges) unless
    ``wet``: then Table 4.1's scene, with bridges between the disks in contact (S_c, f_LB and
    the spring's A are not scaled: they are the thesis's numbers)."""
    st = prepared.state
    width = float(prepared.scene.boundary.width) * scale
    scene = _box_scene(width) if wet else box.dry_scene(width)
    particles = wj.Particles(np.asarray(st.position) * scale, np.asarray(st.radius) * scale,
                             np.asarray(st.species), np.asarray(st.mobile), None)
    params = prepared.params if wet else prepared.params.replace(capillary_force=0.0)
    state = wj.initial_state(scene, particles, params)
    state = state.replace(time=st.time)
    return prepared._replace(scene=scene, state=state, params=params)


def _plot_dry(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(6, 4.5))
    amp = np.asarray(out["amplitude"])
    steady = np.asarray(out["steady"], bool)
    dv, err = np.abs(np.asarray(out["delta_vy"])), np.asarray(out["delta_vy_error"])
    ax.errorbar(amp[steady], dv[steady], err[steady], fmt="o",
                label=f"N = {out['N']}, L = {out['L']:.2f} (steady)")
    ax.errorbar(amp[~steady], dv[~steady], err[~steady], fmt="o", mfc="none", color="C0",
                label="not steady (P_in != P_out), not fitted")
    f = out["fit"]
    grid = np.logspace(np.log10(amp.min()), np.log10(amp.max()), 50)
    ax.plot(grid, f["prefactor"] * grid ** f["exponent"], "C0-",
            label=f"fit {f['prefactor']:.2f} F0^{f['exponent']:.3f}")
    ax.plot(grid, 9.24 * grid**0.64, "k:", label="thesis 9.24 F0^0.64")
    t = out["thesis_N"]
    ax.errorbar(t["amplitude"], np.abs(t["delta_vy"]), t["delta_vy_error"], fmt="s",
                label=f"N = {t['N']} in L = {t['L']:g} (d = {t['mean_diameter']:.2f})")
    if "thesis_N_unit_disks" in out:
        u = out["thesis_N_unit_disks"]
        ax.errorbar(u["amplitude"], np.abs(u["delta_vy"]), u["delta_vy_error"], fmt="^",
                    label=f"N = {u['N']} unit disks in L = {u['L']:.1f}")
    ax.set(xscale="log", yscale="log", xlabel="F0", ylabel="Delta v_y",
           title="Fig. 4.8: dry viscoelastic disks")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
def part_loop(args, s) -> dict:
    prepared = _prepare(s, range(s["loop_seeds"]))
    scene = prepared[0].scene
    params = prepared[0].params.replace(dt=s["dt"])
    state = wj.replicate(scene, [p.state for p in prepared])
    t0 = time.time()
    # fluidize first (the loop starts from a fluid state at 8.8e-3, Fig. 4.24)
    state = wj.run(scene, state, params.replace(drive_amplitude=s["loop_fluidize"]),
                   box.steps_for(s["loop_fluidize_time"], s["dt"]), progress=args.progress).state
    dwell = s["loop_dwell"]
    average = box.box_average(s["dt"], dwell / 2)
    dwell_steps = box.steps_for(dwell, s["dt"], average.window)
    down = wj.ramp_values(s["loop_start"], s["loop_lowest"], -s["loop_down_step"])
    kept = {}

    def on_plateau(leg, k, partial):
        kept[(leg, k)] = (float(np.asarray(partial.values[k]).ravel()[0]), partial.state,
                          np.asarray(partial.fluid[k]))
        _log(f"loop {leg} F0 = {kept[(leg, k)][0]:.4g}: fluid {kept[(leg, k)][2]}")

    loop = box.hysteresis_loop(scene, state, params, down, dwell_steps, average,
                               up_step=s["loop_up_step"], up_plateaus=40,
                               progress=args.progress, on_plateau=on_plateau)
    wall = time.time() - t0
    out = {**_base(s, prepared[0]), "setting": args.setting, "command": _command(args, "loop"),
           "wall_s": wall, "dwell": dwell, "down_step": s["loop_down_step"],
           "up_step": s["loop_up_step"], "solidify": _brackets(loop.solidify),
           "fluidize": _brackets(loop.fluidize)}
    for leg, res in (("down", loop.down), ("up", loop.up)):
        if res is None:
            continue
        out[leg] = {"values": res.values, "fluid": res.fluid,
                    "delta_vy": [a.mean["delta_vy"][..., -1] for a in res.averages],
                    "delta_vy_error": [a.error["delta_vy"][..., -1] for a in res.averages],
                    "bridges_per_disk": [a.mean["bridges_per_disk"][..., -1]
                                         for a in res.averages],
                    "rupture_rate": [a.mean["rupture_rate"][..., -1] for a in res.averages]}
    fs = [b for b in loop.solidify if b is not None]
    ff = [b for b in loop.fluidize if b is not None]
    if fs:
        out["F_s"] = _combine(fs)
    if fs and ff:
        out["F_f"] = _combine(ff)
        out["F_f_over_F_s"] = out["F_f"]["value"] / out["F_s"]["value"]
    # a longer dwell at the last fluid value of the way down and the last solid value of the
    # way up: do the phases hold?
    out["longer_dwell"] = _longer_dwell(args, s, scene, params, kept, average)
    out["wall_s"] = time.time() - t0
    _write("loop", out, _plot_loop(out))
    return out


def _combine(brackets) -> dict:
    """Seeds' brackets: the mean of their midpoints, error = the larger of the mean half width
    and the standard error of the midpoints."""
    mids = np.array([b.value for b in brackets])
    half = np.mean([b.error for b in brackets])
    spread = mids.std(ddof=1) / math.sqrt(len(mids)) if len(mids) > 1 else 0.0
    return {"value": float(mids.mean()), "error": float(max(half, spread)),
            "seeds": len(brackets), "brackets": _brackets(brackets)}


def _longer_dwell(args, s, scene, params, kept, average) -> dict:
    down = sorted(k for k in kept if k[0] == "down")
    up = sorted(k for k in kept if k[0] == "up")
    cases = []
    last_fluid = [k for k in down if np.all(kept[k][2])]
    last_solid = [k for k in up if not np.any(kept[k][2])]
    if last_fluid:
        cases.append(("down: last fluid", kept[last_fluid[-1]]))
    if last_solid:
        cases.append(("up: last solid", kept[last_solid[-1]]))
    if not cases:
        return {}
    out = {}
    for name, (value, state, phase) in cases:
        steps = box.steps_for(s["loop_check_dwell"], s["dt"], average.window)
        res = wj.run(scene, state, params.replace(drive_amplitude=value), steps, average=average,
                     progress=args.progress)
        fluid = wj.phase(res.averages, box.CRITERION)
        out[name] = {"F0": value, "dwell": s["loop_check_dwell"], "phase_before": phase,
                     "fluid_after": fluid, "held": bool(np.all(fluid == phase)),
                     "delta_vy_last": res.averages.mean["delta_vy"][..., -1]}
        _log(f"longer dwell {name} at {value:.4g}: held {out[name]['held']}")
    return out


def _plot_loop(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for leg, c in (("down", "tab:blue"), ("up", "tab:red")):
        if leg in out:
            v = np.asarray(out[leg]["values"], float).reshape(len(out[leg]["values"]), -1)
            d = np.asarray(out[leg]["delta_vy"], float).reshape(v.shape[0], -1)
            ax.plot(v, d, "o-", color=c, label=f"F0 {leg}")
    for thesis in (THESIS["F_s"], THESIS["F_f"]):
        ax.axvline(thesis, color="k", ls=":")
    ax.axhline(box.CRITERION.threshold, color="0.5", ls="--")
    ax.set(xlabel="F0", ylabel="Delta v_y (last window of each plateau)",
           title=f"Figs. 4.24-4.25: dwell {out['dwell']:g} (dotted: thesis F_s, F_f)")
    ax.legend()
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
def _solids_path(width: float, tag: str = "") -> str:
    return os.path.join(FIGURES, f"isochoric_solids_L{width:g}{tag}.npz")


def _freeze(args, s, seeds, out: dict, part: str, width: float | None = None,
            dwell: float | None = None, tag: str = ""):
    """The loop's way into the solid: prepare, fluidize, step F0 down (loop steps and dwell,
    loads scaled by L_loop / L, since F ~ 1/L) until every seed is solid. Returns (scene,
    params, down ramp) or None (written to ``out``) where a seed never froze; the solids go to
    ``isochoric_solids_L<L><tag>.npz`` (a checkpoint) for the statics and vibration parts.
    ``dwell``: the plateaus' length (default the loop's)."""
    width = width or s["L"]
    dwell_time = dwell or s["loop_dwell"]
    RESULTS.check(_solids_path(width, tag))  # before the work, not after it
    scale = s["L"] / width
    prepared = _prepare(s, seeds, width=width)
    scene = prepared[0].scene
    params = prepared[0].params.replace(dt=s["dt"])
    state = wj.replicate(scene, [p.state for p in prepared])
    state = wj.run(scene, state, params.replace(drive_amplitude=s["loop_fluidize"] * scale),
                   box.steps_for(s["loop_fluidize_time"], s["dt"]), progress=args.progress).state
    average = box.box_average(s["dt"], dwell_time / 2,
                              quantities=box.SCALARS + ("granular_temperature",))
    dwell = box.steps_for(dwell_time, s["dt"], average.window)
    out.update({**_base(s, prepared[0]), "dwell": dwell_time,
                "down_step": s["loop_down_step"], "seeds": len(seeds)})

    def log(k, partial):
        _log(f"down F0 = {partial.values[k]:.4g}: fluid {np.asarray(partial.fluid[k])}")

    down = box.ramp_until(scene, state, params,
                          scale * wj.ramp_values(s["loop_start"], s["loop_lowest"],
                                                 -s["loop_down_step"]),
                          dwell, average, fluid=False, progress=args.progress, on_plateau=log)
    if np.any(np.asarray(down.fluid)[-1]):
        out["error"] = "the down ramp did not freeze every seed"
        return None
    last = down.averages[-1]
    out["solid_at"] = float(down.values[-1])
    out["solidify"] = _brackets(box.first_flips(down, to_fluid=False))
    out["solid"] = {k: np.asarray(last.mean[k])[..., -1] for k in
                    ("bridges_per_disk", "kinetic_energy", "granular_temperature",
                     "rupture_rate", "delta_vy", "stretched_bridge_fraction")}
    # the solids themselves (bridges, stretched ones included), for the statics part
    wj.checkpoint.save(RESULTS.claim(_solids_path(width, tag)), down.state,
                       {"setting": args.setting, "L": out["L"], "solid_at": out["solid_at"]})
    _write(part, out)
    return scene, params, average, dwell, down


def part_fluidization(args, s) -> dict:
    """Is F_f a property of the solid or of the protocol? The solids a down ramp (the loop's
    steps and dwell) leaves are jumped at once to each amplitude, and ramped up in steps of
    several sizes (the loop's up leg used 5e-4; the thesis 2e-4, then 1e-3)."""
    t0 = time.time()
    out = {"setting": args.setting, "command": _command(args, "fluidization")}
    frozen = _freeze(args, s, range(s["fluidization_seeds"]), out, "fluidization")
    if frozen is None:
        return _finish("fluidization", out, t0, _plot_fluidization)
    scene, params, average, dwell, down = frozen
    solid_at = out["solid_at"]
    jump_avg = box.box_average(s["dt"], s["jump_dwell"] / 2)
    jumps = box.jump_test(scene, down.state, params, s["jumps"],
                          box.steps_for(s["jump_dwell"], s["dt"], jump_avg.window), jump_avg,
                          progress=args.progress)
    out["jumps"] = {"amplitudes": jumps.amplitudes, "dwell": s["jump_dwell"],
                    "fluid": jumps.fluid, "delta_vy": jumps.delta_vy,
                    "ruptures_per_disk": jumps.ruptures, "brackets": _brackets(jumps.brackets)}
    held = [b for b in jumps.brackets if b is not None]
    if held:
        out["F_f_jump"] = _combine(held)
    _log("jumps:", out["jumps"]["brackets"])
    _write("fluidization", out)
    starts = box.unbatch(down.state)[:s["step_seeds"]]
    steps = np.asarray(s["step_sizes"], float)
    out["ramps"] = {"step_sizes": steps, "dwell": s["loop_dwell"], "seeds": len(starts)}

    def log_up(k, partial):
        out["ramps"]["values"] = partial.values
        out["ramps"]["fluid"] = partial.fluid
        _log(f"up plateau {k}: {np.asarray(partial.values[k])} {np.asarray(partial.fluid[k])}")
        _write("fluidization", out)

    up, brackets = box.step_ramps(scene, wj.replicate(scene, starts), params, solid_at, steps,
                                  s["step_plateaus"], dwell, average, progress=args.progress,
                                  on_plateau=log_up)
    out["ramps"]["brackets"] = [_brackets(b) for b in brackets]
    out["ramps"]["delta_vy"] = [a.mean["delta_vy"][..., -1] for a in up.averages]
    out["ramps"]["ruptures_rate"] = [a.mean["rupture_rate"][..., -1] for a in up.averages]
    return _finish("fluidization", out, t0, _plot_fluidization)


def thesis_up_values(solid_at: float, top: float) -> np.ndarray:
    """The thesis's up leg (section 4.4, Figs. 4.24-4.25): steps of 2e-4 from the solid up to
    9e-3, then steps of 1e-3 (its 1.0e-2, 1.1e-2, ...) up to ``top``."""
    fine = wj.ramp_values(solid_at + 2e-4, 9e-3, 2e-4) if solid_at + 2e-4 <= 9e-3 + 1e-12 \
        else np.zeros(0)
    first = max(1e-2, (math.floor(solid_at / 1e-3 + 1e-9) + 1) * 1e-3)
    coarse = wj.ramp_values(first, top, 1e-3)
    return np.concatenate([fine, coarse])


def _plateaus(k: int, partial) -> dict:
    """A ramp's plateaus 0..k so far: values, phases and the last window's Delta v_y, rupture
    rate and bridges per disk (what the up-leg parts write as they go)."""
    done = partial.averages[:k + 1]
    return {"values": np.asarray(partial.values[:k + 1]),
            "fluid": np.asarray(partial.fluid[:k + 1]),
            **{q: [a.mean[q][..., -1] for a in done]
               for q in ("delta_vy", "rupture_rate", "bridges_per_disk")}}


def part_thesis_ramp(args, s, name: str = "thesis_ramp", tag: str = "") -> dict:
    """Claim 4's up leg with the thesis's own protocol: the down ramp's solids (as the
    fluidization part froze them) stepped up by 2e-4 to 9e-3, then by 1e-3, dwell 1e3 (quick
    and full alike: the dwell is the protocol), until every seed is fluid."""
    t0 = time.time()
    out = {"setting": args.setting, "command": _command(args, name)}
    if tag:  # solids another part froze (freeze_dwell): never refrozen here
        stored = _stored_solids(s, args, tag=tag)
        if stored is None:
            raise OutputExistsError(f"no stored solids {_solids_path(s['L'], tag)} at this "
                                    "setting: run --parts freeze_dwell first")
        out["solids"] = os.path.basename(_solids_path(s["L"], tag))
    else:
        stored = _solids(args, s, out, name, s["thesis_ramp_seeds"])
    if stored is None:
        return _finish(name, out, t0, _plot_thesis_ramp)
    solid_at, solids = stored
    scene = _box_scene(s["L"])
    params = wj.Params(dt=s["dt"], stiffness=1e3, capillary_force=1.0, rupture_separation=0.01,
                       drive_amplitude=solid_at)
    dwell = s["thesis_ramp_dwell"]
    average = box.box_average(s["dt"], dwell / 2)
    values = thesis_up_values(solid_at, s["thesis_ramp_top"])
    out.update({"L": s["L"], "solid_at": solid_at, "dwell": dwell, "planned": values,
                "seeds": s["thesis_ramp_seeds"]})

    def log(k, partial):
        out.update(_plateaus(k, partial))
        _log(f"thesis ramp F0 = {values[k]:.4g}: fluid {out['fluid'][-1]}")
        _write(name, out)

    up = box.ramp_until(scene, wj.replicate(scene, solids[:s["thesis_ramp_seeds"]]), params,
                        values, box.steps_for(dwell, s["dt"], average.window), average,
                        fluid=True, progress=args.progress, on_plateau=log)
    brackets = box.first_flips(up, to_fluid=True, before=solid_at)
    out["brackets"] = _brackets(brackets)
    held = [b for b in brackets if b is not None]
    if held:
        out["F_f"] = _combine(held)
    return _finish(name, out, t0, _plot_thesis_ramp)


def part_thesis_ramp_dwell(args, s) -> dict:
    """The thesis's up leg from the solids frozen with the thesis's dwell (``freeze_dwell``)."""
    return part_thesis_ramp(args, s, "thesis_ramp_dwell", f"_dwell{s['freeze_dwell']:g}")


def part_thesis_n(args, s) -> dict:
    """Are F_s and F_f the disks' size? The thesis's N = 506 in L = 18 at phi = 0.70 needs
    disks of mean diameter 0.75 (the unit-disk packing of N = 506, L = 24.1, scaled down, as
    the dry part does): fluidize, the loop's down ramp with the thesis's dwell until every seed
    is solid (F_s), then the thesis's up leg from there (F_f). A, S_c and f_LB keep the
    thesis's values, so the bridges are relatively longer and the drive per area larger."""
    return _thesis_n(args, s, range(s["thesis_n_seeds"]), "thesis_n")


def part_thesis_n_more(args, s) -> dict:
    """``thesis_n`` for further seeds (``thesis_n_more_seeds``, numbered after thesis_n's), in
    their own file: the summary pools every seed's brackets, so the seed spread of F_s and F_f
    at the thesis's N is measured without repeating the first run. Each seed runs alone and is
    stored as one entry of ``runs``; a later run (``--force``) keeps the stored seeds of the
    same setting, L and dwell that finished and runs only the missing ones (a file of one run, as an
    earlier version wrote, counts as one entry)."""
    first = s["thesis_n_seeds"]
    seeds = args.more_seeds or range(first, first + s["thesis_n_more_seeds"])
    runs = [r for r in _thesis_n_more_runs(_load_part("thesis_n_more"))
            if _same_seed_protocol(r, args, s) and "wall_s" in r]
    done = {seed for r in runs for seed in r.get("seed_numbers", [])}
    for seed in seeds:
        if seed in done:
            _log(f"thesis_n_more: seed {seed} kept from the stored file")
            continue
        runs.append(_thesis_n(args, s, [seed], "thesis_n_more", per_seed_file=True))
    return _runs_file(args, "thesis_n_more", runs)


def _same_seed_protocol(run: dict, args, s) -> bool:
    """Whether a stored per-seed run was made with this setting, dwell and L."""
    return (run.get("setting") == args.setting and run.get("dwell") == s["thesis_n_dwell"]
            and abs(run.get("L", 0.0) - s["L"]) < 1e-9)


def _merge_seed_run(args, s, part: str, run: dict, plot=None) -> None:
    """Write ``run`` as its seeds' entry of the part's ``runs`` file, keeping every stored entry
    of the same protocol for other seeds, finished or still running. The read-merge-write
    holds a lock on the file, so processes running different seeds (``--more-seeds``) share
    one file without losing each other's entries."""
    path = _part_files(part)[0]
    mine = set(run["seed_numbers"])
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        kept = [r for r in _thesis_n_more_runs(_load_part(part))
                if _same_seed_protocol(r, args, s) and not mine & set(r.get("seed_numbers", []))]
        runs = sorted(kept + [run], key=lambda r: min(r.get("seed_numbers", [0])))
        whole = _runs_file(args, part, runs)
        _write(part, whole, plot(whole) if plot is not None else None)


def _load_part(part: str) -> dict | None:
    """A part's stored JSON in the output folder, or None."""
    path = _part_files(part)[0]
    return json.load(open(path)) if os.path.exists(path) else None


def _thesis_n_more_runs(stored: dict | None) -> list[dict]:
    """The per-seed runs of a thesis_n_more file (its ``runs``, or the file itself if it is
    one run)."""
    if not stored:
        return []
    return list(stored["runs"]) if "runs" in stored else [stored]


def _runs_file(args, name: str, runs: list[dict]) -> dict:
    return {"setting": args.setting, "command": _command(args, name), "runs": runs,
            "wall_s": sum(r.get("wall_s", 0.0) for r in runs)}


def _thesis_n(args, s, seeds, name: str, per_seed_file: bool = False) -> dict:
    """One run of the thesis_n protocol over ``seeds`` (batched). With ``per_seed_file`` the
    run is one entry of the part's ``runs`` file, beside the stored entries of other seeds."""
    t0 = time.time()
    out = {"setting": args.setting, "command": _command(args, name)}
    if per_seed_file:
        def write(part, run, fig=None):
            _merge_seed_run(args, s, part, run)

        def finish(part, run, t_start, plot):
            run["wall_s"] = time.time() - t_start
            _merge_seed_run(args, s, part, run, plot)
            return run
    else:
        write, finish = _write, _finish
    n_th = 506 * (s["L"] / 18.0) ** 2
    n_unit = protocols.disks_for(s["phi"], s["L"], 1.4)
    scale = math.sqrt(n_unit / n_th)
    seeds = list(seeds)
    big = _prepare(s, seeds, width=s["L"] / scale)
    prepared = [_scaled(p, scale, wet=True) for p in big]
    scene = prepared[0].scene
    params = prepared[0].params.replace(dt=s["dt"])
    state = wj.replicate(scene, [p.state for p in prepared])
    dwell = s["thesis_n_dwell"]
    average = box.box_average(s["dt"], dwell / 2,
                              quantities=box.SCALARS + ("granular_temperature",))
    dwell_steps = box.steps_for(dwell, s["dt"], average.window)
    out.update({"phi": prepared[0].area_fraction, "L": float(scene.boundary.width),
                "N": prepared[0].n, "mean_diameter": scale, "dt": s["dt"], "dwell": dwell,
                "seeds": len(seeds), "seed_numbers": seeds, "down_step": s["loop_down_step"]})
    state = wj.run(scene, state, params.replace(drive_amplitude=s["loop_fluidize"]),
                   box.steps_for(s["loop_fluidize_time"], s["dt"]), progress=args.progress).state
    def log(leg):
        def on_plateau(k, partial):
            out[leg] = _plateaus(k, partial)
            _log(f"N = {out['N']} {leg} F0 = {partial.values[k]:.4g}: fluid "
                 f"{np.asarray(partial.fluid[k])}")
            write(name, out)
        return on_plateau

    down = box.ramp_until(scene, state, params,
                          wj.ramp_values(s["loop_start"], s["thesis_n_lowest"],
                                         -s["loop_down_step"]),
                          dwell_steps, average, fluid=False, progress=args.progress,
                          on_plateau=log("down"))
    if np.any(np.asarray(down.fluid)[-1]):
        out["error"] = "the down ramp did not freeze every seed"
        return finish(name, out, t0, _plot_thesis_n)
    solid_at = float(down.values[-1])
    fs = [b for b in box.first_flips(down, to_fluid=False) if b is not None]
    out["solid_at"] = solid_at
    out["F_s"] = _combine(fs)
    up = box.ramp_until(scene, down.state, params.replace(drive_amplitude=solid_at),
                        thesis_up_values(solid_at, s["thesis_ramp_top"]), dwell_steps, average,
                        fluid=True, progress=args.progress, on_plateau=log("up"))
    ff = [b for b in box.first_flips(up, to_fluid=True, before=solid_at) if b is not None]
    if ff:
        out["F_f"] = _combine(ff)
        out["F_f_over_F_s"] = out["F_f"]["value"] / out["F_s"]["value"]
    return finish(name, out, t0, _plot_thesis_n)


def _pooled_thesis_n(runs: list[dict]) -> dict:
    """thesis_n and thesis_n_more as one measurement: every seed's F_s and F_f bracket pooled
    by ``_combine`` (runs of another N, L or dwell are not pooled: the first run's count)."""
    runs = [r for r in runs if r.get("F_s") and "wall_s" in r]  # finished runs only
    if not runs:
        return {}
    first = runs[0]
    same = [r for r in runs if all(r.get(k) == first.get(k) for k in ("N", "L", "dwell"))]
    pooled = dict(first)
    fs = [box.Bracket(b["low"], b["high"]) for r in same for b in r["F_s"]["brackets"]]
    pooled["F_s"] = _combine(fs)
    pooled["seeds"] = len(fs)
    ff = [box.Bracket(b["low"], b["high"]) for r in same if r.get("F_f")
          for b in r["F_f"]["brackets"]]
    # a run whose up leg ended solid: its top plateau is a lower bound of that seed's F_f
    pooled["solid_up_to"] = [float(np.max(r["up"]["values"])) for r in same
                             if not r.get("F_f") and r.get("up")]
    pooled.pop("F_f", None)
    pooled.pop("F_f_over_F_s", None)
    if ff:
        pooled["F_f"] = _combine(ff)
        pooled["F_f_over_F_s"] = pooled["F_f"]["value"] / pooled["F_s"]["value"]
        if len(ff) >= 3:  # where the thesis's one loop lies in our seeds' spread
            pooled["F_f_seed_spread"] = box.seed_spread([b.value for b in ff],
                                                        THESIS["F_f"])._asdict()
    return pooled


def _seed_spread_text(spread: dict | None) -> str:
    if not spread:
        return ""
    return (f"; ln F_f over the {spread['n']} seeds: sd {spread['sd_log']:.2f}, the thesis's "
            f"1.25e-2 {-spread['z']:.1f} sd below their mean, {spread['at_or_below']} of "
            f"{spread['n']} seeds at or below it, one more seed at or below it with probability "
            f"{spread['p_below']:.2g} (predictive Student-t)")


def _single_seed_verdict(spread: dict | None) -> str:
    """The thesis's F_f is one loop of one configuration: against the seeds' spread (one more
    seed's predictive distribution), not against the error of our mean."""
    if not spread:
        return ""
    inside = spread["p_below"] >= 0.025  # two-sided 5 %
    return (" for our mean; as one seed's value (the thesis ran one loop) "
            + ("within" if inside else "outside") + " the seed scatter (probability "
            f"{spread['p_below']:.2g} of one at or below it; two-sided 5 % level)")


def _plot_thesis_n(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    runs = out.get("runs", [out])
    for k, run in enumerate(runs):
        for leg, mark in (("down", "v-"), ("up", "^-")):
            if leg not in run:
                continue
            v = np.asarray(run[leg]["values"], float)
            d = np.abs(np.asarray(run[leg]["delta_vy"], float).reshape(len(v), -1))
            numbers = run.get("seed_numbers", range(d.shape[1]))
            for r, seed in zip(range(d.shape[1]), numbers, strict=False):
                ax.plot(v, d[:, r], mark, color=f"C{k}", label=f"{leg}, seed {seed}")
    out = runs[0] if runs else out
    for key, ls in (("F_s", "--"), ("F_f", ":")):
        ax.axvline(THESIS[key], color="k", ls=ls, label=f"thesis {key}")
    ax.set(xlabel="F0", ylabel="|Delta v_y| (last window)",
           title=f"N = {out.get('N', '?')} in L = {out.get('L', 0):g} (mean diameter "
                 f"{out.get('mean_diameter', 0):.2f}), dwell {out.get('dwell', 0):g}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _plot_thesis_ramp(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    if "values" in out:
        v = np.asarray(out["values"], float)
        d = np.asarray(out["delta_vy"], float).reshape(len(v), -1)
        for r in range(d.shape[1]):
            ax.plot(v, np.abs(d[:, r]), "o-", label=f"seed {r}")
        ax.axvline(THESIS["F_f"], color="k", ls=":", label="thesis F_f")
        ax.legend(fontsize=8)
    ax.set(xlabel="F0", ylabel="|Delta v_y| (last window)",
           title=f"Up leg, thesis protocol (dwell {out.get('dwell', 0):g})")
    fig.tight_layout()
    return fig


def part_jump_dt(args, s) -> dict:
    """Is the solid's strength the time step's? The stored solids (frozen at dt = s["dt"])
    jumped to the thesis's melting load at its own dt (1e-4) and others, dwell 1e3: a solid that
    holds at every dt rules the time step out as the cause of a higher F_f."""
    t0 = time.time()
    out = {"setting": args.setting, "command": _command(args, "jump_dt")}
    earlier = _resumable("jump_dt", args, s["L"]) if args.resume else None
    if earlier is not None:
        out = earlier
    stored = _solids(args, s, out, "jump_dt", s["fluidization_seeds"])
    if stored is None:
        return _finish("jump_dt", out, t0, _plot_jump_dt)
    solid_at, solids = stored
    scene = _box_scene(s["L"])
    params = wj.Params(stiffness=1e3, capillary_force=1.0, rupture_separation=0.01)
    state = wj.replicate(scene, solids)
    dwell = s["jump_dt_dwell"]
    if earlier is not None and (abs(earlier["solid_at"] - solid_at) > 1e-12
                                or earlier["amplitudes"] != s["jump_dt_amplitudes"]
                                or earlier["dwell"] != dwell):
        raise OutputExistsError(f"{_part_files('jump_dt')[0]} is of other solids or jumps: "
                                "--force to start again")
    out.update({"L": s["L"], "solid_at": solid_at, "frozen_dt": s["dt"], "dwell": dwell,
                "amplitudes": s["jump_dt_amplitudes"], "runs": out.get("runs", [])})
    for dt in s["jump_dt_dts"]:
        if any(abs(r["dt"] - dt) < 1e-15 for r in out["runs"]):
            continue  # kept from the run this one resumes
        average = box.box_average(dt, dwell / 2)
        t1 = time.time()
        res = box.jump_test(scene, state, params.replace(dt=dt), s["jump_dt_amplitudes"],
                            box.steps_for(dwell, dt, average.window), average,
                            progress=args.progress)
        out["runs"].append({"dt": dt, "fluid": res.fluid, "delta_vy": res.delta_vy,
                            "ruptures_per_disk": res.ruptures, "wall_s": time.time() - t1})
        _log(f"jump at dt = {dt:g}: fluid {res.fluid.tolist()}, ruptures per disk "
             f"{np.round(res.ruptures, 3).tolist()}")
        _write("jump_dt", out)
    return _finish("jump_dt", out, t0, _plot_jump_dt)


def _plot_jump_dt(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    for run in out.get("runs", []):
        r = np.asarray(run["ruptures_per_disk"], float)
        for i, amp in enumerate(out["amplitudes"]):
            ax.plot([run["dt"]] * r.shape[0], r[:, i], "o", label=f"F0 = {amp:g}, dt {run['dt']:g}")
    ax.set(xscale="log", xlabel="dt", ylabel="ruptures per disk in the dwell",
           title=f"Jumps from the solid at {out.get('solid_at', 0):.3g}, dwell "
                 f"{out.get('dwell', 0):g}")
    if out.get("runs"):
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def part_freeze_dwell(args, s) -> dict:
    """Does the way into the solid set its strength? The loop's down ramp with a longer dwell
    (the thesis's 1e3), then jumps of those solids to the thesis's melting load: their
    temperature, stretched-bridge fraction and outcome against the solids of the loop's dwell
    (``--parts fluidization``)."""
    t0 = time.time()
    out = {"setting": args.setting, "command": _command(args, "freeze_dwell")}
    d = s["freeze_dwell"]
    frozen = _freeze(args, s, range(s["freeze_dwell_seeds"]), out, "freeze_dwell", dwell=d,
                     tag=f"_dwell{d:g}")
    if frozen is None:
        return _finish("freeze_dwell", out, t0, _plot_freeze_dwell)
    scene, params, _, _, down = frozen
    jump_time = s["freeze_dwell_jump_dwell"]
    jump_avg = box.box_average(s["dt"], jump_time / 2)
    jumps = box.jump_test(scene, down.state, params, s["freeze_dwell_jumps"],
                          box.steps_for(jump_time, s["dt"], jump_avg.window), jump_avg,
                          progress=args.progress)
    out["jumps"] = {"amplitudes": jumps.amplitudes, "dwell": jump_time, "fluid": jumps.fluid,
                    "delta_vy": jumps.delta_vy, "ruptures_per_disk": jumps.ruptures}
    _log(f"jumps from the dwell-{d:g} solids: fluid {jumps.fluid.tolist()}, ruptures per disk "
         f"{np.round(jumps.ruptures, 3).tolist()}")
    return _finish("freeze_dwell", out, t0, _plot_freeze_dwell)


def _plot_freeze_dwell(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    j = out.get("jumps")
    if j:
        r = np.asarray(j["ruptures_per_disk"], float)
        for seed in range(r.shape[0]):
            ax.plot(j["amplitudes"], r[seed], "o-", label=f"seed {seed}")
        ax.legend(fontsize=7)
    ax.set(xlabel="jump to F0", ylabel="ruptures per disk in the dwell",
           title=f"Solids frozen with dwell {out.get('dwell', 0):g}")
    fig.tight_layout()
    return fig


def _box_scene(width: float):
    """The scene of protocols.isochoric_box (Table 4.1), to read stored solids with."""
    return wj.Scene(wj.PeriodicBox(width), repulsion="nonlinear_spring", bridges="minimal",
                    drag=True, body_forces=("cosine_drive",))


def _stored_solids(s, args, width: float | None = None, tag: str = ""):
    """The solids of the last run at this setting and box size (and ``tag``), if any:
    (solid_at, [unbatched states])."""
    width = width or s["L"]
    path = _solids_path(width, tag)
    if not os.path.exists(path):
        return None
    meta = wj.checkpoint.metadata(path)
    if meta.get("setting") != args.setting or float(meta.get("L", -1)) != width:
        return None
    state = wj.checkpoint.load(path, _box_scene(width))
    return float(meta["solid_at"]), box.unbatch(state)


def _solids(args, s, out: dict, part: str, seeds: int, width: float | None = None):
    """The stored solids at this setting and box size, or new ones frozen by :func:`_freeze`
    (written to ``out``); None where a seed never froze."""
    stored = _stored_solids(s, args, width)
    if stored is not None and len(stored[1]) >= seeds:
        out["solids"] = (f"{os.path.basename(_solids_path(width or s['L']))} (written by an "
                         "earlier run at this setting)")
        return stored
    if _freeze(args, s, range(seeds), out, part, width=width) is None:
        return None
    return _stored_solids(s, args, width)


def part_energy(args, s) -> dict:
    """Claim 10 (App. B) over long fluid runs: the relative difference of the energy injected
    and dissipated from ``energy_from`` after switch-on to the end, (W_in - W_out) / W_in
    (the thesis's eq. B.1), its decay with the integration time (the change of stored energy is
    bounded, so a steady state's difference falls as 1 / T), and the books' residual
    (E - E_a - (W_in - W_out), the integration error alone)."""
    t0 = time.time()
    prepared = _prepare(s, range(s["energy_seeds"]))
    t2 = float(prepared[0].state.time)
    every = box.steps_for(s["window"], s["dt"])
    average = box.box_average(s["dt"], s["window"])
    record = wj.Record(("total_energy", "energy_injected", "energy_dissipated"), every=every)
    t_from = t2 + s["energy_from"]
    ens = box.drive_ensemble(prepared, s["energy_amplitudes"], s["energy_duration"], average,
                             t_from=t_from, params=prepared[0].params.replace(dt=s["dt"]),
                             record=record, progress=args.progress)
    rec = ens.records
    t, *series = box.energy_records(rec)
    e, w_in, w_out = (x.reshape(t.size, -1) for x in series)  # (T, replicas)
    a = int(np.nonzero(t >= t_from - 1e-9)[0][0])
    injected = w_in[a:] - w_in[a]
    dissipated = w_out[a:] - w_out[a]
    span = t[a:] - t[a]
    with np.errstate(invalid="ignore", divide="ignore"):
        relative = (injected - dissipated) / injected
    stored = (e[a:] - e[a]) / injected[-1]
    out = {**_base(s, prepared[0]), "setting": args.setting, "command": _command(args, "energy"),
           "amplitude": ens.amplitude, "seed": ens.seed, "fluid": ens.fluid,
           "t_drive_on": t2, "t_from": t_from, "duration": s["energy_duration"],
           "relative_difference": relative[-1], "stored_change_over_injected": stored[-1],
           "books_residual": box.books_residual(rec, t_from),
           "span": span[1:], "relative_difference_by_span": relative[1:],
           "thesis": THESIS["energy_balance"]}
    fl = np.asarray(ens.fluid, bool)
    if fl.any():
        r = np.abs(np.asarray(relative[-1]))[fl]
        out["fluid_replicas"] = int(fl.sum())
        out["relative_difference_fluid_median"] = float(np.median(r))
        out["relative_difference_fluid_max"] = float(np.max(r))
        out["books_residual_fluid_max"] = float(np.max(np.asarray(out["books_residual"])[fl]))
    return _finish("energy", out, t0, _plot_energy)


def _plot_energy(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    span = np.asarray(out["span"], float)
    rel = np.abs(np.asarray(out["relative_difference_by_span"], float)).reshape(span.size, -1)
    for r in range(rel.shape[1]):
        ax.plot(span, rel[:, r], lw=0.8, label=f"F0 = {out['amplitude'][r]:g}, seed "
                                               f"{out['seed'][r]}")
    ax.axhline(out["thesis"], color="k", ls=":", label="thesis eq. B.1")
    ax.set(xscale="log", yscale="log", xlabel="integration time T",
           ylabel="|W_in - W_out| / W_in", title="App. B: energy balance of fluid states")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def part_statics(args, s) -> dict:
    """Claim 8 by gradients: the down ramp's solids loaded quasi-statically by the cosine drive
    (bridges and structure as the dynamics left them) at several S_c: the threshold, its
    mechanism, the implicit d ln F / d ln S_c, and the secant slope over the S_c grid."""
    t0 = time.time()
    out = {"setting": args.setting, "command": _command(args, "statics")}
    L = s["statics_L"]
    earlier = _resumable("statics", args, L) if args.resume else None
    stored = _solids(args, s, out if earlier is None else {}, "statics", s["statics_seeds"], L)
    if stored is None:
        return _finish("statics", out, t0, _plot_statics)
    solid_at, solids = stored
    if earlier is not None:
        if abs(earlier.get("solid_at", -1) - solid_at) > 1e-12:
            raise OutputExistsError(f"{_part_files('statics')[0]} is of other solids (frozen at "
                                    f"{earlier.get('solid_at')}, stored ones at {solid_at}): "
                                    "--force to start again")
        out = earlier
    scene = _box_scene(L)
    params = wj.Params(dt=s["dt"], stiffness=1e3, capillary_force=1.0)
    scs = np.asarray(s["statics_rupture_separations"], float)
    # S_c = 0.01 (the thesis's, where xi_gradient is read) first: a stopped run keeps it
    order = sorted(range(scs.size), key=lambda k: (abs(scs[k] - 0.01) > 1e-12, k))
    done = {(p["seed"], p["rupture_separation"]) for p in out.get("points", [])}
    out.update({"L": L, "solid_at": solid_at, "rupture_separations": scs,
                "points": out.get("points", [])})
    for r, solid in enumerate(solids[:s["statics_seeds"]]):
        for k in order:
            if (r, float(scs[k])) in done:
                continue  # kept from the run this one resumes
            t1 = time.time()
            point = {"seed": r, "rupture_separation": float(scs[k])}
            try:
                res = box.quasistatic_yield(scene, solid, params, [scs[k]], start=solid_at,
                                            growth=s["statics_growth"])
            except wj.InvalidInputError as err:  # e.g. no equilibrium at the load it froze at
                point["error"] = str(err)
            else:
                point.update(threshold=float(res.thresholds[0]),
                             FL=float(res.thresholds[0] * L),
                             mechanism=res.mechanisms[0], log_slope=float(res.log_slopes[0]),
                             ruptures=int(res.ruptures[0]),
                             bracket=_jsonable(res.brackets[0]))
            point["wall_s"] = time.time() - t1
            out["points"].append(point)
            _log(f"statics seed {r}, S_c = {scs[k]:g}: {point}")
            _write("statics", out)
    _statics_summary(out)
    return _finish("statics", out, t0, _plot_statics)


RESUMABLE = ("statics", "jump_dt", "viscosity")


def _resumable(part: str, args, width: float) -> dict | None:
    """The JSON of a stopped run of ``part`` at this setting and box size, to continue (its
    files become this run's); None when there is none."""
    path = _part_files(part)[0]
    if not os.path.exists(path):
        return None
    earlier = json.load(open(path))
    if earlier.get("setting") != args.setting or float(earlier.get("L", -1)) != width:
        raise OutputExistsError(f"{path} is of another run (setting {earlier.get('setting')}, "
                                f"L = {earlier.get('L')}): --force to start again")
    RESULTS.regenerate(_part_files(part))
    _log(f"resuming {part}: {len(earlier.get('points', earlier.get('runs', [])))} entries kept")
    return earlier


def _statics_summary(out: dict) -> None:
    """xi_gradient: the seed mean of the implicit d ln F / d ln S_c at S_c = 0.01; xi_secant:
    the slope of the seed-averaged ln F over the S_c grid (seeds with every S_c)."""
    pts = [p for p in out["points"] if "error" not in p]
    local = np.array([p["log_slope"] for p in pts if abs(p["rupture_separation"] - 0.01)
                      < 1e-12])
    if local.size:
        out["xi_gradient"] = {
            "value": float(local.mean()),
            "error": float(local.std(ddof=1) / math.sqrt(local.size)) if local.size > 1
            else None, "at_rupture_separation": 0.01, "seeds": int(local.size),
            "mechanisms": [p["mechanism"] for p in pts
                           if abs(p["rupture_separation"] - 0.01) < 1e-12],
            "FL": [p["FL"] for p in pts if abs(p["rupture_separation"] - 0.01) < 1e-12]}
    scs = sorted(set(float(x) for x in out["rupture_separations"]))
    seeds = sorted({p["seed"] for p in pts})
    full = [r for r in seeds if len({p["rupture_separation"] for p in pts
                                     if p["seed"] == r}) == len(scs)]
    if len(scs) > 1 and full:
        logf = [[math.log(next(p["threshold"] for p in pts if p["seed"] == r
                               and p["rupture_separation"] == sc)) for sc in scs] for r in full]
        out["xi_secant"] = float(np.polyfit(np.log(scs), np.mean(logf, axis=0), 1)[0])
        out["xi_secant_seeds"] = len(full)


def _plot_statics(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(6, 4.5))
    pts = [p for p in out.get("points", []) if "error" not in p]
    for r in sorted({p["seed"] for p in pts}):
        mine = sorted((p for p in pts if p["seed"] == r), key=lambda p: p["rupture_separation"])
        sc = [p["rupture_separation"] for p in mine]
        fl = [p["FL"] for p in mine]
        ax.plot(sc, fl, "o-", label=f"seed {r} (quasi-static)")
        for p in mine:
            ax.annotate(p["mechanism"][0], (p["rupture_separation"], p["FL"]), fontsize=7)
    if "solid_at" in out:
        ax.axhline(out["solid_at"] * out["L"], color="b", ls=":",
                   label="F L where the down ramp froze")
    ax.set(xscale="log", yscale="log", xlabel="S_c", ylabel="F0 L at quasi-static yield",
           title="Claim 8 by statics (f: fold, r: rupture)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def part_vibration(args, s) -> dict:
    """Does the integrator heat or cool the undamped solid? The stored solids (b = 0, no rupture
    expected) run at the load they froze at for the same time at each dt: the granular
    temperature (eq. 1.3, about the local mean flow) per window, its drift, the stretched-bridge
    fraction and the ruptures. In exact dynamics nothing dissipates a rupture-free solid."""
    t0 = time.time()
    out = {"setting": args.setting, "command": _command(args, "vibration")}
    stored = _solids(args, s, out, "vibration", s["statics_seeds"])
    if stored is None:
        return _finish("vibration", out, t0, _plot_vibration)
    solid_at, solids = stored
    scene = _box_scene(s["L"])
    params = wj.Params(stiffness=1e3, capillary_force=1.0, rupture_separation=0.01,
                       drive_amplitude=solid_at)
    state = wj.replicate(scene, solids)
    out.update({"L": s["L"], "solid_at": solid_at, "time": s["vibration_time"], "runs": []})
    window = s["vibration_time"] / 10
    for dt in s["vibration_dts"]:
        average = box.box_average(dt, window, quantities=("granular_temperature",
                                                          "stretched_bridge_fraction",
                                                          "kinetic_energy", "delta_vy"))
        steps = box.steps_for(s["vibration_time"], dt, average.window)
        t1 = time.time()
        res = wj.run(scene, state, params.replace(dt=dt), steps, average=average,
                     progress=args.progress)
        a = res.averages
        temp = np.asarray(a.mean["granular_temperature"])  # (replicas, windows)
        t = np.asarray(a.time_end)
        t = t[0] if t.ndim > 1 else t
        broken = (np.asarray(res.state.books.bridges_ruptured, float)
                  - np.asarray(state.books.bridges_ruptured, float))
        run = {"dt": dt, "window_time": t, "granular_temperature": temp,
               "temperature_change": temp[:, -1] / temp[:, 0] - 1,
               "stretched_bridge_fraction": np.asarray(a.mean["stretched_bridge_fraction"])[
                   :, -1], "ruptures": broken, "wall_s": time.time() - t1}
        out["runs"].append(run)
        _log(f"vibration dt = {dt:g}: T {temp[:, 0]} -> {temp[:, -1]}, ruptures {broken}")
        _write("vibration", out)
    return _finish("vibration", out, t0, _plot_vibration)


def _plot_vibration(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for run in out.get("runs", []):
        t = np.asarray(run["window_time"], float)
        for r, temp in enumerate(np.asarray(run["granular_temperature"], float)):
            ax.plot(t, temp, "-" if r == 0 else "--", label=f"dt = {run['dt']:g}" if r == 0
                    else None)
    ax.set(xlabel="t", ylabel="granular temperature", yscale="log",
           title="The undamped solid at the load it froze at")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _plot_fluidization(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    if "jumps" in out:
        j = out["jumps"]
        amp = np.asarray(j["amplitudes"], float)
        for r, d in enumerate(np.asarray(j["delta_vy"], float)):
            ax.plot(amp, np.abs(d) + 1e-6, "o-", label=f"jump from solid, seed {r}")
    ramps = out.get("ramps") or {}
    if "delta_vy" in ramps:
        v = np.asarray(ramps["values"], float)
        d = np.asarray(ramps["delta_vy"], float).reshape(v.shape)
        steps = list(ramps["step_sizes"]) * int(ramps.get("seeds", 1))
        for r, step in enumerate(steps):
            ax.plot(v[:, r], np.abs(d[:, r]) + 1e-6, "s--", ms=3,
                    label=f"ramp in steps of {step:g} (seed {r // len(ramps['step_sizes'])})")
    ax.axvline(THESIS["F_f"], color="k", ls=":", label="thesis F_f")
    if "solid_at" in out:
        ax.axvline(out["solid_at"], color="b", ls=":", label="solid start")
    ax.set(xlabel="F0", ylabel="|Delta v_y| (last window) + 1e-6", yscale="log",
           title="Fluidization from the solid: jumps vs ramps")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
PROFILE_QUANTITIES = (*box.SCALARS, "profile_velocity", "profile_area_fraction",
                      "profile_temperature", "profile_bridges", "profile_rupture_rate",
                      "profile_stress", "profile_shear_rate", "profile_count",
                      "profile_contacts")


def _profile_run(args, s, prepared, amps, duration: float, window: float,
                 histograms=()) -> dict:
    """Replicas of one prepared box driven at the amplitudes ``amps`` (one batched run), the
    profiles of its last averaging window, Delta v_y and the momentum per bin by window (for the
    balance's d(rho U_y)/dt and to see whether the flow is steady), and the stress checks."""
    scene = prepared.scene
    amps = np.asarray(amps, float)
    state = wj.replicate(scene, prepared.state, len(amps))
    average = box.box_average(s["dt"], window, quantities=PROFILE_QUANTITIES,
                              histograms=histograms)
    steps = box.steps_for(duration, s["dt"], average.window)
    t0 = time.time()
    res = wj.run(scene, state, prepared.params.replace(dt=s["dt"], drive_amplitude=amps), steps,
                 average=average, chunk_steps=20_000, progress=args.progress)
    wall = time.time() - t0
    a = res.averages
    fluid = wj.phase(a, box.CRITERION)
    out = {**_base(s, prepared), "wall_s": wall, "amplitude": amps, "fluid": fluid,
           "x": np.asarray(a.centers),
           "window": [float(a.time_start[0, -1]), float(a.time_end[0, -1])]}
    prof = {}
    for q in PROFILE_QUANTITIES:
        if q.startswith("profile_"):
            prof[q] = a.mean[q][:, -1]
            prof[q + "_error"] = a.error[q][:, -1]
    out["profiles"] = prof
    for q in ("delta_vy", "bridges_per_disk", "stretched_bridge_fraction", "rupture_rate"):
        out[q] = a.mean[q][:, -1]
        out[q + "_error"] = a.error[q][:, -1]
    # the last window's mean counts per sample, per replica
    out["distributions"] = {h.quantity: {"counts": a.mean[h.name][:, -1],
                                         "edges": a.edges[h.name]} for h in histograms}
    # the momentum density per bin and window (mass = area, so phi U_y), for the balance's
    # d(rho U_y)/dt term: a flow still speeding up stores part of the drive's momentum
    momentum = np.asarray(a.mean["profile_area_fraction"])[..., 0] * np.asarray(
        a.mean["profile_velocity"])[..., 1]
    mid = 0.5 * (np.asarray(a.time_start[0]) + np.asarray(a.time_end[0]))
    out["by_window"] = {"time": mid, "delta_vy": a.mean["delta_vy"],
                        "delta_vy_error": a.error["delta_vy"], "momentum_y": momentum}
    out["checks"] = _profile_checks(out)
    return out


def part_profiles(args, s) -> dict:
    prepared = _prepare(s, [0], width=s["profiles_L"])[0]
    hist = (wj.Histogram("bridges_per_disk"), wj.Histogram("repulsive_force", 40, (0.0, 4.0)),
            wj.Histogram("bridge_force", 20, (0.0, 1.0)),
            wj.Histogram("bridge_separation", 20, (0.0, 0.01)),
            wj.Histogram("bridges_vs_area_fraction", 20, (0.4, 0.9)),
            wj.Histogram("strongest_force_position"))
    run = _profile_run(args, s, prepared, s["profiles_amplitudes"], s["profiles_duration"],
                       s["profiles_window"], hist)
    out = {"setting": args.setting, "command": _command(args, "profiles"), **run}
    _write("profiles", out, _plot_profiles(out))
    return out


def part_viscosity(args, s) -> dict:
    """Fig. 4.20: the local viscosity of the steady fluid, eta = |S_xy| / |dv_y/dx| per bin,
    collapsed over several total area fractions and amplitudes (multiples of each phi's F_s at
    this L, from the phase diagram's F_s L), against rho_c - rho with rho_c = 0.84; the thesis
    draws eta ~ (rho_c - rho)^-1 as a guide line. Each phi is one batched run of its amplitudes;
    the file is written after each phi (a stopped run keeps what it measured; ``--resume`` keeps
    the stored phi values and runs the settings' others)."""
    L = s["viscosity_L"]
    earlier = _resumable("viscosity", args, L) if args.resume else None
    out = {"setting": args.setting, "command": _command(args, "viscosity"), "L": L, "dt": s["dt"],
           "rho_c": 0.84, "fs_multiples": s["viscosity_multiples"],
           "duration": s["viscosity_duration"], "window": s["viscosity_window"], "runs": []}
    if earlier is not None:
        if (earlier["fs_multiples"] != out["fs_multiples"]
                or earlier["duration"] != out["duration"]):
            raise OutputExistsError("the stored viscosity runs used other amplitudes or "
                                    "durations: --force to start again")
        out["runs"] = earlier["runs"]
    t0 = time.time()
    for phi in s["viscosity_fractions"]:
        # (runs stored before target_phi was kept: the prepared phi is within 0.005 of it)
        if any(abs(r.get("target_phi", r["phi"]) - phi) < 5e-3 for r in out["runs"]):
            continue  # kept from the run this one resumes
        prepared = _prepare(s, [0], width=L, phi=phi)[0]
        fs = _fs_guess(phi) / L
        amps = fs * np.asarray(s["viscosity_multiples"], float)
        run = _profile_run(args, s, prepared, amps, s["viscosity_duration"],
                           s["viscosity_window"])
        _log(f"viscosity phi {phi}: fluid {run['fluid']}, Delta v_y by window "
             f"{np.round(np.asarray(run['by_window']['delta_vy']), 3).tolist()} "
             f"({run['wall_s']:.0f} s)")
        keep = {k: run[k] for k in ("phi", "N", "amplitude", "fluid", "wall_s", "window",
                                    "by_window", "checks", "delta_vy", "delta_vy_error")}
        keep["F_s_estimate"] = fs
        keep["target_phi"] = phi
        out["runs"].append(keep)
        out["runs"].sort(key=lambda r: r["phi"])
        out["collapse"] = _viscosity_collapse(out)
        _write("viscosity", out)
    return _finish("viscosity", out, t0, _plot_viscosity)


def _viscosity_points(out: dict):
    """(area fraction, eta, T_G, run index) of every fluid bin where the profiles check measured
    eta (shear rate above 0.3x its run's largest), over all runs and amplitudes."""
    pts = []
    entries = [e for run in out["runs"] for e in run["checks"]["replicas"]]
    for k, entry in enumerate(entries):  # k: one (phi, F0) run
        v = entry.get("viscosity")
        if v:
            for p, e, t in zip(v["area_fraction"], v["eta"], v["temperature"], strict=True):
                pts.append((p, e, t, k))
    return np.asarray(pts, float).reshape(-1, 4)


def _viscosity_collapse(out: dict) -> dict | None:
    pts = _viscosity_points(out)
    sel = pts[:, 0] < out["rho_c"]
    if sel.sum() < 3:
        return None
    fit = box.power_law(out["rho_c"] - pts[sel, 0], pts[sel, 1])
    # the same with T_G as a second variable: eta ~ (rho_c - rho)^a T_G^b, least squares in logs
    a = np.column_stack([np.ones(sel.sum()), np.log(out["rho_c"] - pts[sel, 0]),
                         np.log(pts[sel, 2])])
    coef = np.linalg.lstsq(a, np.log(pts[sel, 1]), rcond=None)[0]
    resid = np.log(pts[sel, 1]) - a @ coef
    cov = np.linalg.inv(a.T @ a) * np.sum(resid**2) / max(sel.sum() - 3, 1)
    one = np.log(pts[sel, 1]) - np.log(fit.prefactor) - fit.exponent * a[:, 1]
    # neighbouring bins of one run are correlated, so the pooled fit's error (points taken as
    # independent) is too small: the spread of the runs' own exponents is the honest one
    each = []
    for k in sorted({int(v) for v in pts[sel, 3]}):
        mine = sel & (pts[:, 3] == k)
        if mine.sum() >= 3:
            each.append(box.power_law(out["rho_c"] - pts[mine, 0], pts[mine, 1]).exponent)
    spread = (float(np.std(each, ddof=1) / np.sqrt(len(each))) if len(each) > 1 else None)
    return {"fit_vs_rho_c_minus_rho": fit._asdict(), "points": int(sel.sum()),
            "exponent_by_run": each, "exponent_error_from_runs": spread,
            "runs": len({int(v) for v in pts[sel, 3]}),
            "with_temperature": {"exponent_rho": float(coef[1]),
                                 "exponent_rho_error": float(np.sqrt(cov[1, 1])),
                                 "exponent_temperature": float(coef[2]),
                                 "exponent_temperature_error": float(np.sqrt(cov[2, 2])),
                                 "log_scatter": float(np.std(resid))},
            "log_scatter_rho_only": float(np.std(one))}


def _steadiness(visc: dict) -> float:
    """The largest relative change of Delta v_y between the last two windows of any run."""
    worst = 0.0
    for run in visc["runs"]:
        dv = np.asarray(run["by_window"]["delta_vy"])
        if dv.shape[-1] > 1:
            worst = max(worst, float(np.max(np.abs(dv[:, -1] - dv[:, -2]) / np.abs(dv[:, -1]))))
    return worst


def _plot_viscosity(out) -> plt.Figure:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    pts = _viscosity_points(out)
    if len(pts):
        sc = axes[0].scatter(out["rho_c"] - pts[:, 0], pts[:, 1], c=np.log10(pts[:, 2]), s=12)
        fig.colorbar(sc, ax=axes[0], label="log10 T_G")
        sc = axes[1].scatter(pts[:, 2], pts[:, 1], c=pts[:, 0], s=12)
        fig.colorbar(sc, ax=axes[1], label="local area fraction")
        c = out.get("collapse")
        if c:
            f = c["fit_vs_rho_c_minus_rho"]
            below = out["rho_c"] - pts[pts[:, 0] < out["rho_c"], 0]
            xs = np.geomspace(below.min(), below.max())
            err = max(f["exponent_error"], c.get("exponent_error_from_runs") or 0.0)
            axes[0].plot(xs, f["prefactor"] * xs ** f["exponent"], "r-",
                         label=f"pooled fit: exponent {f['exponent']:.2f} +- {err:.2f}")
            axes[0].plot(xs, f["prefactor"] * xs[len(xs) // 2] ** (f["exponent"] + 1) / xs,
                         "k--", label="thesis guide: exponent -1")
            axes[0].legend(fontsize=8)
    axes[0].set(xscale="log", yscale="log", xlabel="rho_c - rho (rho_c = 0.84)", ylabel="eta",
                title=f"Fig. 4.20 (top), L = {out['L']:g}")
    axes[1].set(xscale="log", yscale="log", xlabel="T_G", ylabel="eta",
                title="Fig. 4.20 (bottom)")
    fig.tight_layout()
    return fig


def _profile_checks(prof: dict) -> dict:
    """The stress checks of a profiles run (its JSON or the dict it writes), with d(rho U_y)/dt
    from its last two windows: the summary recomputes them from the stored profiles, so the
    rules below apply to a stored run too (in memory only)."""
    bw = prof.get("by_window") or {}
    rate = None
    if len(bw.get("time", [])) > 1:
        momentum, mid = np.asarray(bw["momentum_y"]), np.asarray(bw["time"])
        rate = (momentum[:, -1] - momentum[:, -2]) / (mid[-1] - mid[-2])
    return _stress_checks(prof["profiles"], np.asarray(prof["x"]), prof["L"], prof["N"],
                          np.asarray(prof["amplitude"]), prof["fluid"], rate)


def _stress_checks(prof, x, L, n, amps, fluid, momentum_rate=None) -> dict:
    """Eq. 4.6 in the solid, S_xy(x) = n L F0 / (2 pi) sin(2 pi x / L), and the momentum balance
    dS_xy/dx = n(x) F_y(x) - d(rho U_y)/dt in either state (the rate from the last two
    windows, ``momentum_rate``, (replicas, bins); the integrand's mean, the net force that
    moves the centre of mass, removed): the measured amplitude of the sine against the
    prediction (its error from the bins' errors, taken as independent), and the fluid's
    viscosity eta = |S_xy| / |shear rate| against area fraction."""
    st = np.asarray(prof["profile_stress"])  # (replicas, bins, part, a, b)
    sxy = st[..., 0, 1].sum(-1)  # kinetic + static, (replicas, bins)
    sxy_error = np.sqrt((np.asarray(prof["profile_stress_error"])[..., 0, 1] ** 2).sum(-1))
    sine = np.sin(2 * np.pi * x / L)
    out = {"replicas": []}
    rho = n / L**2
    count = np.asarray(prof["profile_count"])  # disks per bin (mean)
    width = x[1] - x[0]
    for k, f0 in enumerate(amps):
        amp_meas = float(np.sum(sxy[k] * sine) / np.sum(sine * sine))
        amp_error = float(np.sqrt(np.sum((sine * sxy_error[k]) ** 2)) / np.sum(sine * sine))
        predicted = rho * L * f0 / (2 * np.pi)
        local_n = count[k] / (width * L)

        def balance(integrand):
            # integrate over x to the bin centres (midpoint rule), the periodic part only
            integrand = integrand - integrand.mean()
            integral = (np.cumsum(integrand) - 0.5 * integrand) * width
            integral -= integral.mean()
            return float(np.sum(integral * sine) / np.sum(sine * sine))

        force = local_n * f0 * np.cos(2 * np.pi * x / L)
        amp_int = balance(force)
        entry = {"F0": float(f0), "fluid": bool(fluid[k]), "Sxy_sine_amplitude": amp_meas,
                 "Sxy_sine_amplitude_error": amp_error, "relative_error": amp_error / amp_meas,
                 "eq_4_6_amplitude": predicted, "ratio_to_eq_4_6": amp_meas / predicted,
                 "momentum_balance_amplitude": amp_int,
                 "ratio_to_momentum_balance": amp_meas / amp_int,
                 "Sxx_relative_spread": float(np.std(st[k, :, :, 0, 0].sum(-1))
                                              / abs(np.mean(st[k, :, :, 0, 0].sum(-1))))}
        if momentum_rate is not None:
            with_rate = balance(force - momentum_rate[k])
            entry["momentum_balance_with_rate_amplitude"] = with_rate
            entry["ratio_to_momentum_balance_with_rate"] = amp_meas / with_rate
        rate = np.asarray(prof["profile_shear_rate"])[k]
        phi = np.asarray(prof["profile_area_fraction"])[k][:, 0]
        big = np.abs(rate) > 0.3 * np.max(np.abs(rate))
        if fluid[k] and big.sum() >= 3:
            eta = np.abs(sxy[k][big] / rate[big])
            temperature = np.asarray(prof["profile_temperature"])[k]
            entry["viscosity"] = {"area_fraction": phi[big], "eta": eta,
                                  "temperature": temperature[big], "bins": int(big.sum())}
            sel = phi[big] < 0.84
            if sel.sum() >= 3:
                fit = box.power_law(0.84 - phi[big][sel], eta[sel])
                entry["viscosity"]["fit_vs_0.84_minus_phi"] = fit._asdict()
        out["replicas"].append(entry)
    return out


def _plot_profiles(out) -> plt.Figure:
    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5))
    x = np.asarray(out["x"])
    p = out["profiles"]
    labels = [f"F0 = {f:g} ({'fluid' if fl else 'solid'})"
              for f, fl in zip(out["amplitude"], out["fluid"], strict=True)]
    panels = [("profile_velocity", lambda v: v[..., 1], "drift v_y"),
              ("profile_shear_rate", lambda v: v, "shear rate dv_y/dx"),
              ("profile_area_fraction", lambda v: v[..., 0], "area fraction"),
              ("profile_temperature", lambda v: v, "granular temperature"),
              ("profile_bridges", lambda v: v, "bridges per disk"),
              ("profile_rupture_rate", lambda v: v, "ruptures per disk per time"),
              ("profile_stress", lambda v: v[..., 0, 1].sum(-1), "S_xy (kinetic + static)"),
              ("profile_stress", lambda v: v[..., 1, 0, 0], "S_xx static")]
    for ax, (q, fn, title) in zip(axes.ravel(), panels, strict=True):
        v = fn(np.asarray(p[q]))
        for k in range(v.shape[0]):
            ax.plot(x, v[k], label=labels[k])
        ax.set(title=title, xlabel="x")
    L, n = out["L"], out["N"]
    for k, f0 in enumerate(out["amplitude"]):
        if not out["fluid"][k]:
            axes[1, 2].plot(x, n / L**2 * L * f0 / (2 * np.pi) * np.sin(2 * np.pi * x / L),
                            "k:", label="eq. 4.6")
    axes[0, 0].legend(fontsize=7)
    axes[1, 2].legend(fontsize=7)
    fig.suptitle(f"Figs. 4.9-4.15: L = {L:g}, N = {n}, averaged over t = "
                 f"{out['window'][0]:.0f}..{out['window'][1]:.0f}")
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
def _down_ramp(args, s, prepared, start, factor, dwell, extra_params=None, plateaus=40):
    """F_s by a geometric ramp down from a fluid state (start may be per replica)."""
    scene = prepared[0].scene
    start = np.atleast_1d(np.asarray(start, float))
    state = wj.replicate(scene, [p.state for p in prepared])
    params = prepared[0].params.replace(dt=s["dt"], **(extra_params or {}))
    # fluidize at 1.5x the start, then step down
    state = wj.run(scene, state, params.replace(drive_amplitude=1.5 * start),
                   box.steps_for(100.0, s["dt"]), progress=args.progress).state
    average = box.box_average(s["dt"], dwell / 2)
    dwell_steps = box.steps_for(dwell, s["dt"], average.window)
    values = start[None, :] * factor ** np.arange(plateaus)[:, None]

    def log(k, partial):
        _log(f"ramp down plateau {k}: F0 {np.asarray(partial.values[k]).round(6)} fluid "
             f"{np.asarray(partial.fluid[k])}")

    res = box.ramp_until(scene, state, params, values, dwell_steps, average, fluid=False,
                         progress=args.progress, on_plateau=log)
    return res, box.first_flips(res, to_fluid=False)


LOCALITY_QUANTITIES = {"profile_temperature": "T_G", "profile_shear_rate": "shear rate",
                       "profile_bridges": "bridges per disk",
                       "profile_rupture_rate": "rupture rate"}


def part_locality(args, s) -> dict:
    """Section 4.5's argument for F ~ 1/L: at a fixed F0 L every box has the same solid-state
    stress profile (eq. 4.6), so a local rheology gives the fluid the same temperature, shear
    rate, bridges and ruptures at the same local stress, whatever L. The steady fluid at the
    amplitudes ``locality_FL / L`` for each L in ``locality_sizes`` (one seed, one batched run
    per L, profiles of the last window), each profile averaged over the bins of three classes
    of local stress (``driven_box.by_local_stress``), and the largest L's class means over the
    smallest's. A ratio away from 1 is a non-local fluid: F_s L need not be constant."""
    t0 = time.time()
    out = {"setting": args.setting, "command": _command(args, "locality"), "dt": s["dt"],
           "FL": s["locality_FL"], "duration": s["locality_duration"],
           "window": s["locality_window"], "runs": []}
    for L in s["locality_sizes"]:
        prepared = _prepare(s, [0], width=L)[0]
        amps = np.asarray(s["locality_FL"], float) / L
        run = _profile_run(args, s, prepared, amps, s["locality_duration"], s["locality_window"])
        classes = {}
        for q in LOCALITY_QUANTITIES:
            # the shear rate's sign follows the sine: its magnitude is the local rheology's
            values = np.asarray(run["profiles"][q], float)
            values = np.abs(values) if q == "profile_shear_rate" else values
            c = [box.by_local_stress(run["x"], L, values[r], run["profiles"][q + "_error"][r])
                 for r in range(len(amps))]
            classes[q] = {"mean": [k.mean for k in c], "error": [k.error for k in c]}
            edges, bins = c[0].edges, c[0].bins
        out["class_edges"] = edges
        out["runs"].append({
            "L": float(prepared.scene.boundary.width), "N": prepared.n,
            "phi": prepared.area_fraction, "amplitude": amps, "fluid": run["fluid"],
            "delta_vy": run["delta_vy"], "delta_vy_error": run["delta_vy_error"],
            "delta_vy_by_window": run["by_window"]["delta_vy"], "x": run["x"],
            "class_bins": bins, "classes": classes, "wall_s": run["wall_s"],
            "profiles": {q: run["profiles"][q] for q in LOCALITY_QUANTITIES}})
        _log(f"locality L = {L:g}: fluid {np.asarray(run['fluid'])}, Delta v_y "
             f"{np.round(np.asarray(run['delta_vy']), 3).tolist()} ({run['wall_s']:.0f} s)")
        _write("locality", out)
    out["comparison"] = _locality_comparison(out)
    return _finish("locality", out, t0, _plot_locality)


def _locality_comparison(out: dict) -> list[dict]:
    """The largest L's class means over the smallest L's, per F0 L and quantity."""
    runs = sorted(out["runs"], key=lambda r: r["L"])
    small, large = runs[0], runs[-1]
    if small is large:
        return []
    rows = []
    for k, fl in enumerate(out["FL"]):
        if not (small["fluid"][k] and large["fluid"][k]):
            rows.append({"FL": fl, "both_fluid": False})
            continue
        row = {"FL": fl, "both_fluid": True, "L": [small["L"], large["L"]],
               "delta_vy_over_L": [abs(small["delta_vy"][k]) / small["L"],
                                   abs(large["delta_vy"][k]) / large["L"]]}
        for q in LOCALITY_QUANTITIES:
            a = np.asarray(small["classes"][q]["mean"][k], float)
            da = np.asarray(small["classes"][q]["error"][k], float)
            b = np.asarray(large["classes"][q]["mean"][k], float)
            db = np.asarray(large["classes"][q]["error"][k], float)
            ratio = b / a
            row[q] = {"ratio": ratio, "error": np.abs(ratio) * np.hypot(da / a, db / b)}
        rows.append(row)
    return rows


def _plot_locality(out) -> plt.Figure:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for run in out["runs"]:
        x = np.asarray(run["x"], float) / run["L"]
        for k, fl in enumerate(out["FL"]):
            style = dict(ls="-" if k == 0 else "--", marker=".",
                         label=f"L = {run['L']:g}, F0 L = {fl:g}")
            for ax, q in zip(axes, ("profile_temperature", "profile_shear_rate"), strict=True):
                ax.plot(x, np.asarray(run["profiles"][q][k], float), **style)
    for ax, q in zip(axes, ("profile_temperature", "profile_shear_rate"), strict=True):
        ax.set(xlabel="x / L", ylabel=LOCALITY_QUANTITIES[q],
               title=f"{LOCALITY_QUANTITIES[q]} at a fixed F0 L (sec. 4.5)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def part_sizes(args, s) -> dict:
    """F_s L at each L by one protocol (a geometric down ramp, one seed), then some L again
    with longer dwells (``sizes_dwell_checks``: [L, dwell, start over the thesis's F_s[, seed]]):
    does F_s L depend on the dwell, or on the seed? A run continues the part's JSON where the
    protocol is the same (sizes and checks it measured are kept, not redone)."""
    out = {"setting": args.setting, "command": _command(args, "sizes"), "phi": s["phi"],
           "dt": s["dt"], "factor": s["sizes_factor"], "dwell": s["sizes_dwell"], "sizes": []}
    path = _part_files("sizes")[0]
    old = _load_part("sizes") or {}
    if old and all(old.get(k) == out[k] for k in ("setting", "phi", "dt", "factor", "dwell")):
        out["sizes"] = [e for e in old.get("sizes", []) if e["L"] in s["sizes"]]
        out["dwell_checks"] = old.get("dwell_checks", [])
    t0 = time.time()
    done = {e["L"] for e in out["sizes"]}
    for L in s["sizes"]:
        if L in done:
            _log(f"size L = {L}: kept from {path}")
            continue
        out["sizes"].append(_size_entry(args, s, L, s["sizes_dwell"], 1.8))
        out["sizes"].sort(key=lambda e: e["L"])
        _write("sizes", out)
    out.setdefault("dwell_checks", [])
    for L, dwell, above, *seed in s.get("sizes_dwell_checks", []):
        seed = int(seed[0]) if seed else 0
        if any(c["L"] == L and c["dwell"] == dwell and c.get("seed", 0) == seed
               for c in out["dwell_checks"]):
            _log(f"size L = {L}, dwell {dwell:g}, seed {seed}: kept from {path}")
            continue
        out["dwell_checks"].append(_size_entry(args, s, L, dwell, above, seed))
        _write("sizes", out)
    return _finish("sizes", out, t0, _plot_sizes)


def _size_entry(args, s, L: float, dwell: float, above: float, seed: int = 0) -> dict:
    """One down ramp at box size L from ``above`` x the thesis's F_s = 0.148 / L (one seed)."""
    t1 = time.time()
    prepared = _prepare(s, [seed], width=L)
    res, flips = _down_ramp(args, s, prepared, above * THESIS["FsL_070"] / L,
                            s["sizes_factor"], dwell)
    b = flips[0]
    entry = {"L": L, "N": prepared[0].n, "phi": prepared[0].area_fraction, "dwell": dwell,
             "seed": seed, "start_over_thesis": above, "values": res.values, "fluid": res.fluid,
             "started_fluid": bool(np.all(np.asarray(res.fluid)[0])),
             "wall_s": time.time() - t1}
    if b is not None:
        entry.update(F_s=_jsonable(b), FsL=b.value * L, FsL_error=b.error * L)
    _log(f"size L = {L}, dwell {dwell:g}: {entry.get('FsL')}")
    return entry


THESIS_DWELL = 1000.0  # the thesis's dwell per ramp plateau (section 4.4)


def _fsl_fit(points: list[dict]) -> dict:
    """Table 4.3's quantity over every (L, seed) point of one dwell (``box.inverse_size_fit``)."""
    L = [c["L"] for c in points]
    fit = box.inverse_size_fit(L, [c["FsL"] / c["L"] for c in points],
                               [c["error"] / c["L"] for c in points])
    return {**fit._asdict(), "L": L, "dwell": points[0]["dwell"]}


def _plot_sizes(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 4))
    rows = [r for r in out["sizes"] if "FsL" in r]
    ax.errorbar([r["L"] for r in rows], [r["FsL"] for r in rows],
                [r["FsL_error"] for r in rows], fmt="o",
                label=f"F_s L (down ramp, dwell {out['dwell']:g})")
    for k, c in enumerate(out.get("dwell_checks", [])):
        if "FsL" in c:
            ax.errorbar([c["L"]], [c["FsL"]], [c["FsL_error"]], fmt="s", color=f"C{k + 1}",
                        label=f"L = {c['L']:g}, dwell {c['dwell']:g}"
                              + (f", seed {c['seed']}" if c.get("seed") else ""))
    ax.axhline(THESIS["FsL_070"], color="k", ls=":", label="thesis 0.148")
    ax.set(xlabel="L", ylabel="F_s L", title="Table 4.3 / Fig. 4.28")
    ax.legend()
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
def part_rupture(args, s) -> dict:
    sc = np.asarray(s["rupture_separations"], float)
    prepared = _prepare(s, [0], rupture_separation=float(sc.max()))
    replicas = [prepared[0]] * len(sc)
    start = 1.8 * THESIS["F_s"] * (sc / 0.01) ** THESIS["xi"]
    t0 = time.time()
    res, flips = _down_ramp(args, s, replicas, start, s["rupture_factor"], s["rupture_dwell"],
                            extra_params={"rupture_separation": sc})
    out = {**_base(s, prepared[0]), "setting": args.setting, "command": _command(args, "rupture"),
           "wall_s": time.time() - t0, "rupture_separation": sc, "values": res.values,
           "fluid": res.fluid, "F_s": _brackets(flips)}
    ok = [k for k, b in enumerate(flips) if b is not None and b.low != b.high]
    if len(ok) >= 3:
        fit = box.power_law(sc[ok], [flips[k].value for k in ok],
                            [flips[k].error for k in ok])
        out["xi_sweep"] = fit._asdict()
    _write("rupture", out, _plot_rupture(out))
    return out


def part_rupture_dwell(args, s) -> dict:
    """Does the S_c scaling of F_s depend on the dwell? The rupture part's ramp again with a
    longer dwell (``rupture_check_dwell``), each S_c starting at ``rupture_check_start`` x the
    F_s the rupture part found (same seed, same factor): xi from both."""
    return _rupture_dwell(args, s, s["rupture_check_dwell"], "rupture_dwell")


def part_rupture_dwell_thesis(args, s) -> dict:
    """``rupture_dwell`` with the thesis's dwell (``rupture_thesis_dwell``, 1e3 time units per
    plateau): is xi = 0.74 the long-dwell limit of the sweep? It starts from rupture_dwell's
    F_s where that part has run (the closer dwell: fewer plateaus), else from rupture's."""
    base = "rupture_dwell" if os.path.exists(_part_files("rupture_dwell")[0]) else "rupture"
    return _rupture_dwell(args, s, s["rupture_thesis_dwell"], "rupture_dwell_thesis", base)


def _rupture_dwell(args, s, dwell: float, name: str, base: str = "rupture") -> dict:
    path = _part_files(base)[0]
    if not os.path.exists(path):
        raise OutputExistsError(f"no {path}: run --parts {base} first")
    first = json.load(open(path))
    if first.get("setting") != args.setting:
        raise OutputExistsError(f"{path} is of the {first.get('setting')} setting: run --parts "
                                f"{base} at this setting first")
    sc = np.asarray(first["rupture_separation"], float)
    found = list(first["F_s"])
    if any(b is None for b in found):
        raise OutputExistsError(f"{path} has S_c values without F_s: nothing to start from")
    start = s["rupture_check_start"] * np.array([b["high"] for b in found])
    prepared = _prepare(s, [0], rupture_separation=float(sc.max()))
    t0 = time.time()
    res, flips = _down_ramp(args, s, [prepared[0]] * len(sc), start, s["rupture_factor"],
                            dwell, extra_params={"rupture_separation": sc})
    out = {**_base(s, prepared[0]), "setting": args.setting,
           "command": _command(args, name), "wall_s": time.time() - t0,
           "rupture_separation": sc, "dwell": dwell,
           "first_part": base, "first_dwell": first.get("dwell", s["rupture_dwell"]),
           "start": start,
           "values": res.values, "fluid": res.fluid, "F_s": _brackets(flips),
           "first_F_s": found, "first_xi_sweep": first.get("xi_sweep")}
    # a replica solid on the first plateau: its F_s lies above the start (a lower bound only)
    out["started_solid"] = [bool(b is not None and b.low == b.high) for b in flips]
    ok = [k for k, b in enumerate(flips) if b is not None and b.low != b.high]
    if len(ok) >= 3:
        out["xi_sweep"] = box.power_law(sc[ok], [flips[k].value for k in ok],
                                        [flips[k].error for k in ok])._asdict()
    _write(name, out, _plot_rupture(out))
    return out


def _plot_rupture(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 4))
    sc = np.asarray(out["rupture_separation"])
    rows = [(sc[k], b) for k, b in enumerate(out["F_s"]) if b is not None]
    ax.errorbar([r[0] for r in rows], [r[1]["value"] for r in rows],
                [r[1]["error"] for r in rows], fmt="o", label="F_s (down ramp)")
    grid = np.logspace(np.log10(sc.min()), np.log10(sc.max()), 20)
    ax.plot(grid, THESIS["F_s"] * (grid / 0.01) ** 0.74, "k:", label="thesis slope 0.74")
    if "xi_sweep" in out:
        f = out["xi_sweep"]
        ax.plot(grid, f["prefactor"] * grid ** f["exponent"], "C0-",
                label=f"fit xi = {f['exponent']:.3f} +- {f['exponent_error']:.3f}")
    ax.set(xscale="log", yscale="log", xlabel="S_c", ylabel="F_s", title="Fig. 4.27")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
# where each phase ramp starts (1.8x this guess of F_s L): Table 4.3's two points (0.148 at
# 0.70, 0.46 at 0.82) and rough guesses elsewhere; not a thesis curve
def _fs_guess(phi: float) -> float:
    return float(np.interp(phi, [0.525, 0.62, 0.70, 0.82, 0.84], [0.06, 0.105, 0.15, 0.42, 0.6]))


def part_phase(args, s) -> dict:
    out = {"setting": args.setting, "command": _command(args, "phase"), "dt": s["dt"],
           "L": s["phase_L"], "rows": []}
    t0 = time.time()
    wide = s["phase_wide_rupture"]
    for phi in s["phase_fractions"]:
        prepared = _prepare(s, [0], width=s["phase_L"], phi=phi, rupture_separation=wide)
        sc = np.array([0.01, wide])
        start = 1.8 * _fs_guess(phi) / s["phase_L"] * (sc / 0.01) ** THESIS["xi"]
        scene = prepared[0].scene
        params = prepared[0].params.replace(dt=s["dt"], rupture_separation=sc)
        state = wj.replicate(scene, prepared[0].state, 2)
        state = wj.run(scene, state, params.replace(drive_amplitude=1.5 * start),
                       box.steps_for(100.0, s["dt"]), progress=args.progress).state
        average = box.box_average(s["dt"], s["phase_dwell"] / 2)
        dwell = box.steps_for(s["phase_dwell"], s["dt"], average.window)
        values = start[None, :] * s["phase_factor"] ** np.arange(40)[:, None]
        plateaus = []
        out["in_progress"] = {"phi": phi, "rupture_separation": sc, "plateaus": plateaus}

        def on_plateau(leg, k, p, phi=phi, plateaus=plateaus):
            # every plateau goes to the JSON at once: a stopped run keeps what it measured
            plateaus.append({"leg": leg, "F0": np.asarray(p.values[k]),
                             "fluid": np.asarray(p.fluid[k])})
            _log(f"phase {phi} {leg} {k}: {np.asarray(p.values[k])} {np.asarray(p.fluid[k])}")
            _write("phase", out)

        loop = box.hysteresis_loop(scene, state, params, values, dwell, average,
                                   up_factor=1 / s["phase_factor"],
                                   up_plateaus=s["phase_up_plateaus"],
                                   progress=args.progress, on_plateau=on_plateau)
        del out["in_progress"]
        row = {"phi": prepared[0].area_fraction, "N": prepared[0].n,
               "rupture_separation": sc, "solidify": _brackets(loop.solidify),
               "fluidize": _brackets(loop.fluidize),
               "started_fluid": np.asarray(loop.down.fluid)[0]}
        out["rows"].append(row)
        _write("phase", out)
    return _finish("phase", out, t0, _plot_phase)


def _plot_phase(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(6, 4.5))
    L = out["L"]
    ax.plot([0.70, 0.82], [THESIS["FsL_070"], THESIS["FsL_082"]], "k*", ms=10,
            label="thesis F_s L, S_c = 0.01 (Table 4.3)")
    for key, k, style, label in (("solidify", 0, "bo", "F_s L, S_c = 0.01"),
                                 ("fluidize", 0, "r^", "F_f L, S_c = 0.01"),
                                 ("solidify", 1, "gs", "F_s L, S_c = 0.05"),
                                 ("fluidize", 1, "mv", "F_f L, S_c = 0.05")):
        pts = [(r["phi"], r[key][k]) for r in out["rows"] if r[key][k] is not None]
        ax.errorbar([p[0] for p in pts], [p[1]["value"] * L for p in pts],
                    [p[1]["error"] * L for p in pts], fmt=style, label=label)
    ax.set(xlabel="phi", ylabel="F0 L", yscale="log", title="Fig. 4.26")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
def summary(args) -> dict:
    """Merge the parts' JSON into figures/isochoric.json (the issue's keys) and the README."""
    parts = {p: _load_part(p) for p in PARTS}
    ens = parts["ensemble"] or {}
    out = {"phi": ens.get("phi"), "L": ens.get("L"), "N": ens.get("N"), "dt": ens.get("dt"),
           "setting": {p: (v or {}).get("setting") for p, v in parts.items()},
           "command": "python experiments/chapter4.py" + (" --full" if args.full else ""),
           "parts": sorted(p for p, v in parts.items() if v), "thesis": THESIS}
    out["F_c"] = _as_bracket(ens.get("F_c"))
    if parts["dt"]:
        out["F_c_half_dt"] = _as_bracket(parts["dt"].get("F_c"))
    loop = parts["loop"] or {}
    out["F_s"], out["F_f"] = loop.get("F_s"), loop.get("F_f")
    out["F_f_over_F_s"] = loop.get("F_f_over_F_s")
    flu = parts["fluidization"] or {}
    out["F_f_by_protocol"] = _fluidization_protocols(
        loop, flu, [parts["thesis_ramp"] or {}, parts["thesis_ramp_dwell"] or {}])
    tn = _pooled_thesis_n([parts["thesis_n"] or {},
                           *_thesis_n_more_runs(parts["thesis_n_more"])])
    if tn.get("F_s"):
        out["thesis_N"] = {k: tn.get(k) for k in ("N", "L", "mean_diameter", "dwell", "seeds",
                                                  "F_s", "F_f", "F_f_over_F_s", "solid_up_to",
                                                  "F_f_seed_spread")}
    jd = parts["jump_dt"] or {}
    if jd.get("runs"):
        # the time-step check of F_f: per dt, how many solids each jump melted
        out["F_f_dt_check"] = {
            "solid_at": jd["solid_at"], "frozen_dt": jd["frozen_dt"], "dwell": jd["dwell"],
            "runs": [{"dt": r["dt"], "amplitudes": jd["amplitudes"],
                      "melted": np.asarray(r["fluid"], bool).sum(axis=0).tolist(),
                      "seeds": len(r["fluid"]),
                      "ruptures_per_disk": np.asarray(r["ruptures_per_disk"]).tolist()}
                     for r in jd["runs"]]}
    if out["F_f"] is None and flu.get("F_f_jump"):
        # the loop's slow up leg never melted the solid: F_f is the jump's (protocol named)
        out["F_f"] = dict(flu["F_f_jump"], protocol=f"jump from the solid frozen at "
                          f"{flu['solid_at']:g}, dwell {flu['jumps']['dwell']:g}")
        out["F_f_over_F_s"] = out["F_f"]["value"] / flu["solid_at"]
    dry = parts["dry"] or {}
    if dry:
        _dry_fit(dry)  # the current fit rule on the stored points, in memory only
        out["dry_exponent"] = {"value": dry["fit"]["exponent"],
                               "error": dry["fit"]["exponent_error"],
                               "points": dry["fit"]["points"]}
        out["dry_prefactor"] = {"value": dry["fit"]["prefactor"],
                                "error": dry["fit"]["prefactor_error"]}
    checks = (parts["dry_checks"] or {}).get("analysis")
    if checks:
        out["dry_checks"] = {"amplitude": parts["dry_checks"]["amplitude"], **checks}
    rup = parts["rupture"] or {}
    out["xi_sweep"] = rup.get("xi_sweep")
    if (parts["rupture_dwell"] or {}).get("xi_sweep"):
        out["xi_sweep_longer_dwell"] = dict(parts["rupture_dwell"]["xi_sweep"],
                                            dwell=parts["rupture_dwell"]["dwell"])
    if (parts["rupture_dwell_thesis"] or {}).get("xi_sweep"):
        out["xi_sweep_thesis_dwell"] = dict(parts["rupture_dwell_thesis"]["xi_sweep"],
                                            dwell=parts["rupture_dwell_thesis"]["dwell"])
    stat = parts["statics"] or {}
    if "rows" in stat and "points" not in stat:
        # a file of per-seed rows (every S_c of a seed at once): the same numbers as points
        stat["points"] = [
            {"seed": r["seed"], "rupture_separation": float(sc), "threshold": f, "FL": fl,
             "mechanism": m, "log_slope": g, "ruptures": n}
            for r in stat["rows"] if "error" not in r
            for sc, f, fl, m, g, n in zip(stat["rupture_separations"], r["thresholds"], r["FL"],
                                          r["mechanisms"], r["log_slopes"], r["ruptures"],
                                          strict=True)]
    if stat.get("points"):
        _statics_summary(stat)  # a stopped run's points count too
    out["xi_gradient"] = stat.get("xi_gradient")
    if stat.get("xi_secant") is not None:
        out["xi_statics_secant"] = stat["xi_secant"]
    sizes = parts["sizes"] or {}
    # one protocol for every L (the down ramp of the sizes part); the loop's F_s (another dwell
    # and step) only where the sizes part has no L = 18
    ran = SETTINGS.get(sizes.get("setting"), {})
    fsl = [{"L": r["L"], "FsL": r["FsL"], "error": r["FsL_error"],
            "protocol": f"down ramp, factor {sizes.get('factor', ran.get('sizes_factor'))}, "
                        f"dwell {sizes.get('dwell', ran.get('sizes_dwell'))}"}
           for r in sizes.get("sizes", []) if "FsL" in r]
    if loop.get("F_s") and not any(abs(r["L"] - loop["L"]) < 1e-9 for r in fsl):
        fsl.insert(0, {"L": loop["L"], "FsL": loop["F_s"]["value"] * loop["L"],
                       "error": loop["F_s"]["error"] * loop["L"],
                       "protocol": f"hysteresis loop, steps {loop['down_step']:g}, dwell "
                                   f"{loop['dwell']:g}"})
    out["FsL_by_L"] = fsl
    out["FsL_dwell_checks"] = [{"L": c["L"], "dwell": c["dwell"], "seed": c.get("seed", 0),
                                "FsL": c["FsL"], "error": c["FsL_error"]}
                               for c in sizes.get("dwell_checks", []) if "FsL" in c]
    thesis_dwell = [c for c in out["FsL_dwell_checks"] if c["dwell"] == THESIS_DWELL]
    if len({c["L"] for c in thesis_dwell}) >= 2:
        out["FsL_fit"] = _fsl_fit(thesis_dwell)
    if (parts.get("locality") or {}).get("comparison"):
        out["locality"] = parts["locality"]["comparison"]
    out["energy_balance"] = ens.get("energy_balance")
    long = parts.get("energy") or {}
    if long.get("fluid_replicas"):
        out["energy_balance"] = {**(out["energy_balance"] or {}), "long_runs": {
            k: long[k] for k in ("fluid_replicas", "duration", "relative_difference_fluid_median",
                                 "relative_difference_fluid_max", "books_residual_fluid_max",
                                 "relative_difference", "stored_change_over_injected")}}
        out["energy_balance"]["long_runs"]["integration_time"] = (
            long["t_drive_on"] + long["duration"] - long["t_from"])
    prof = parts["profiles"] or {}
    if prof:
        prof["checks"] = _profile_checks(prof)  # the current rules on the stored profiles
        out["profiles_checks"] = prof["checks"]
        out["stretched_bridge_fraction"] = {
            "F0": prof["amplitude"], "fluid": prof["fluid"],
            "value": prof["stretched_bridge_fraction"],
            "error": prof["stretched_bridge_fraction_error"]}
    if prof:
        out["stretched_bridge_fraction"]["beyond_tolerance"] = _stretched_beyond(prof)
    visc = parts["viscosity"] or {}
    if visc.get("runs"):
        visc["runs"].sort(key=lambda r: r["phi"])  # a resumed run appended its phi values
        visc["collapse"] = _viscosity_collapse(visc)  # the current fit on the stored points
        out["viscosity_collapse"] = {**(visc["collapse"] or {}), "L": visc["L"],
                                     "phi": [r["phi"] for r in visc["runs"]],
                                     "fs_multiples": visc["fs_multiples"],
                                     "steadiness": _steadiness(visc)}
    if parts["phase"]:
        out["phase_diagram"] = parts["phase"]["rows"]
    rows = readme_rows(out, parts)
    out["readme_rows"] = rows
    if args.readme:
        from reporting import replace_readme_block

        head = ("| claim | thesis | ours | deviation | command (setting, wall time on this "
                "machine, one core) |\n|---|---|---|---|---|")
        replace_readme_block("chapter4-table", head + "\n" + "\n".join(rows),
                             title="The driven wet box (chapter 4)")
    path = os.path.join(FIGURES, "isochoric.json")
    os.makedirs(FIGURES, exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(out, f, indent=1, default=_jsonable)
    os.replace(path + ".tmp", path)
    _log("wrote", path)
    return out


def _fluidization_protocols(loop: dict, flu: dict, thesis_ramps: list) -> list:
    """F_f as each protocol found it: the thesis's up leg (from each kind of stored solid), the
    loop's up leg, single jumps, step ramps."""
    rows = []
    for tr in thesis_ramps:
        if "values" not in tr:
            continue
        v = np.asarray(tr["values"], float)
        row = {"protocol": f"thesis's up leg from the solid at {tr['solid_at']:.3g}"
                           + (f" ({tr['solids']})" if tr.get("solids") else "")
                           + f" (steps 2e-4 to 9e-3, then 1e-3; dwell {tr['dwell']:g}), "
                           f"{tr['seeds']} seed(s)"
                           + ("" if "brackets" in tr else f", stopped after {v.size} plateaus"),
               "F_f": tr.get("F_f")}
        if row["F_f"] is None:
            row["solid_up_to"] = float(v.max())
        rows.append(row)
    if loop.get("up"):
        ff = loop.get("F_f")
        rows.append({"protocol": f"loop up leg, steps {loop['up_step']:g}, dwell "
                                 f"{loop['dwell']:g}", "F_f": ff,
                     "solid_up_to": None if ff else float(np.max(loop["up"]["values"]))})
    if flu.get("jumps"):
        j = flu["jumps"]
        rows.append({"protocol": f"jump from the solid at {flu['solid_at']:g}, dwell "
                                 f"{j['dwell']:g}", "F_f": flu.get("F_f_jump"),
                     "brackets": j["brackets"]})
    ramps = flu.get("ramps") or {}
    if "values" in ramps:
        v = np.asarray(ramps["values"], float)
        f = np.asarray(ramps["fluid"], bool)
        steps = list(ramps["step_sizes"]) * int(ramps.get("seeds", 1))
        for r, step in enumerate(steps):
            hit = np.nonzero(f[:, r])[0]
            row = {"protocol": f"ramp, steps {step:g}, dwell {ramps['dwell']:g}"}
            if hit.size:
                low = v[hit[0] - 1, r] if hit[0] else flu["solid_at"]
                row["F_f"] = _jsonable(box.Bracket(float(low), float(v[hit[0], r])))
            else:
                row["F_f"], row["solid_up_to"] = None, float(v[-1, r])
            rows.append(row)
    return rows


def _wall_s(part: dict) -> float:
    """A part's wall time: its last run's, or the sum over its points or runs where a resumed
    run kept those of an earlier one."""
    kept = [sum(e.get("wall_s", 0.0) for k in keys for e in part.get(k, [])
                if isinstance(e, dict))
            for keys in (("points",), ("runs",), ("sizes", "dwell_checks"))]
    return max([part.get("wall_s", float("nan"))] + kept) if part else float("nan")


def _freeze_dwell_text(parts: dict) -> str:
    fd = parts.get("freeze_dwell") or {}
    if "jumps" not in fd:
        return ""
    j = fd["jumps"]
    melted = np.asarray(j["fluid"], bool).sum(axis=0)
    solid = fd.get("solid", {})
    temp = np.mean(solid.get("granular_temperature", [np.nan]))
    stretched = np.mean(solid.get("stretched_bridge_fraction", [np.nan]))
    flu = (parts.get("fluidization") or {}).get("solid", {})
    before = np.mean(flu.get("granular_temperature", [np.nan]))
    return (f"; solids frozen with dwell {fd['dwell']:g} (at {fd['solid_at']:g}): temperature "
            f"{temp:.2g} (dwell {(parts.get('fluidization') or {}).get('dwell', 0):g}: "
            f"{before:.2g}), stretched fraction {stretched:.2f}; jumped for {j['dwell']:g}: "
            + ", ".join(f"{m}/{len(j['fluid'])} melted at {a:g}"
                        for a, m in zip(j["amplitudes"], melted, strict=True)))


def _dt_check_text(out: dict) -> str:
    check = out.get("F_f_dt_check")
    if not check:
        return ""
    bits = [f"{m}/{r['seeds']} melted at F0 = {a:g}, dt = {r['dt']:g}"
            for r in check["runs"] for a, m in zip(r["amplitudes"], r["melted"], strict=True)]
    return (f"; time step: solids frozen at dt = {check['frozen_dt']:g} jumped for "
            f"{check['dwell']:g}: " + ", ".join(bits))


def _pm(v, e, digits=3) -> str:
    return f"{v:.{digits}g} +- {e:.2g}" if e is not None else f"{v:.{digits}g}"


def _verdict(ours, error, thesis, thesis_error=0.0) -> str:
    """Relative deviation and whether it exceeds twice the combined error."""
    d = (ours - thesis) / thesis
    sigma = math.hypot(error or 0.0, thesis_error or 0.0)
    beyond = abs(ours - thesis) > 2 * sigma
    return f"{d:+.0%} ({'beyond' if beyond else 'within'} 2 sigma)"


TOLERANCES = (0.0, 5e-4, 1e-3, 2e-3)


def _stretched_beyond(prof: dict) -> dict:
    """The stretched-bridge fraction counting only separations beyond a tolerance, from the
    bridge-separation histogram (bin edges on multiples of 5e-4) over all bridges
    (bridges per disk x N / 2): how much of Fig. 4.22's number depends on what "no longer
    overlapping" means when the bridges of a solid sit within 1e-3 of contact."""
    h = prof["distributions"]["bridge_separation"]
    edges = np.asarray(h["edges"])
    total = np.asarray(prof["bridges_per_disk"]) * prof["N"] / 2
    out = {}
    for tol in TOLERANCES:
        k = int(np.searchsorted(edges, tol - 1e-12))
        beyond = np.asarray(h["counts"])[:, k:].sum(-1)
        out[f"{tol:g}"] = beyond / total
    return out


def _phase_verdict(ph: dict) -> str:
    """F_s L against Table 4.3 where a row sits at phi = 0.70 (+- 0.01), the order of the lines,
    and F_f / F_s."""
    bits, L = [], ph["L"]
    for r in ph["rows"]:
        s0 = r["solidify"][0]
        if s0 and abs(r["phi"] - 0.70) < 0.01:
            bits.append(f"F_s L at phi {r['phi']:.3f} "
                        + _verdict(s0["value"] * L, s0["error"] * L, THESIS["FsL_070"]))
    both = [r for r in ph["rows"] if r["solidify"][1] and r["fluidize"][0]]
    if both:
        above = all(r["solidify"][1]["value"] > r["fluidize"][0]["value"] for r in both)
        bits.append("the S_c = 0.05 solidification line lies "
                    + ("above" if above else "not everywhere above")
                    + " the S_c = 0.01 fluidization line")
    ratios = [r["fluidize"][0]["value"] / r["solidify"][0]["value"] for r in ph["rows"]
              if r["fluidize"][0] and r["solidify"][0]]
    if ratios:
        bits.append(f"F_f / F_s = {min(ratios):.1f}-{max(ratios):.1f} (thesis 1.54 at 0.70; "
                    "row 4b)")
    return "; ".join(bits) or "-"


def _statics_text(stat: dict | None) -> str:
    if not stat or not stat.get("xi_gradient"):
        return "; from gradients: not run"
    g = stat["xi_gradient"]
    fl = ", ".join(f"{x:.3g}" for x in g["FL"])
    return (f"; from gradients (quasi-static yield of {g['seeds']} frozen solids at S_c = "
            f"{g['at_rupture_separation']:g}): implicit d ln F / d ln S_c = "
            + (_pm(g["value"], g["error"]) if g["error"] is not None else f"{g['value']:.3g}")
            + f" (mechanisms {', '.join(g['mechanisms'])}; yield at F L = {fl})"
            + (f", secant over S_c = {', '.join(f'{x:g}' for x in stat['rupture_separations'])}"
               f" ({stat['xi_secant_seeds']} seeds): {stat['xi_secant']:.2f}"
               if stat.get("xi_secant") is not None else ""))


def _statics_verdict(stat: dict | None) -> str:
    """What the gradient route says, from its mechanisms: folds do not depend on S_c at all."""
    if not stat or not stat.get("xi_gradient"):
        return ""
    mechanisms = stat["xi_gradient"]["mechanisms"]
    if all(m == "fold" for m in mechanisms):
        return ("; gradients: every quasi-static threshold at S_c = 0.01 is a fold (no S_c "
                "dependence), so the sweep's xi is not a static strength of the frozen solid")
    return f"; gradients: mechanisms {', '.join(mechanisms)}"


def _dry_checks_text(checks: dict | None) -> str:
    """Row 3's checks of the prefactor: each cause's Delta v_y over seed 0's."""
    if not checks:
        return ""
    ratios = checks["over_seed_0"]
    text = (f"; checks at F0 = {', '.join(f'{a:g}' for a in checks['amplitude'])}, Delta v_y "
            "over seed 0's: " + ", ".join(f"{k.replace('seed 0, ', '')} {v:.2f}"
                                          for k, v in ratios.items()))
    if checks.get("prefactor_seed_error") is not None:
        text += (f"; prefactor at the exponent 0.64 over {len(checks['prefactor_by_seed'])} "
                 f"seeds {_pm(checks['prefactor_seed_mean'], checks['prefactor_seed_error'])}")
    if checks.get("damping_log_slope") is not None:
        text += (f"; d ln Delta v_y / d ln damping = {checks['damping_log_slope']:.2f}")
    return text


def _dry_checks_verdict(checks: dict | None) -> str:
    if not checks or checks.get("prefactor_seed_error") is None:
        return ""
    text = ("; prefactor " + _verdict(checks["prefactor_seed_mean"],
                                      checks["prefactor_seed_error"], 9.24))
    need = checks.get("damping_for_thesis_prefactor")
    if need is not None:
        text += f": the thesis's 9.24 would need the damping x {need:.2g}"
    return text


def _row_sizes(out: dict, fsl: list[dict], command: str) -> str:
    """Row 9: F_s L by dwell (the thesis's dwell first, seeds of one L merged where they froze
    on the same plateau), the thesis's quantity (the slope of F = a / L) and the intercept."""
    checks = out.get("FsL_dwell_checks", [])

    def by_l(points):
        merged = {}
        for c in points:
            merged.setdefault((c["L"], round(c["FsL"], 6)), []).append(c)
        return ", ".join(f"L = {L:g}: {_pm(cs[0]['FsL'], cs[0]['error'])}"
                         + (f" ({len(cs)} seeds)" if len(cs) > 1 else "")
                         for (L, _), cs in sorted(merged.items()))

    thesis_dwell = [c for c in checks if c["dwell"] == THESIS_DWELL]
    others = [c for c in checks if c["dwell"] != THESIS_DWELL]
    fit = out.get("FsL_fit")
    text = []
    if thesis_dwell:
        text.append(f"with the thesis's dwell {THESIS_DWELL:g}: " + by_l(thesis_dwell))
    if fit:
        text.append(f"fit F_s = a / L over these {fit['points']} points: a = "
                    f"{_pm(fit['slope'], fit['slope_error'])} (chi2 per dof "
                    f"{fit['chi2_per_dof']:.1f}; unweighted {fit['slope_unweighted']:.3f})"
                    + (f", with an intercept F_s = {fit['slope_free']:.3f} / L "
                       f"{fit['intercept']:+.2g} +- {fit['intercept_error']:.1g}"
                       if fit.get("intercept") is not None else ""))
    text.append(f"{fsl[0]['protocol']} (one seed): " + by_l(fsl))
    if others:
        text.append("other dwells: " + ", ".join(
            f"L = {c['L']:g} dwell {c['dwell']:g}: {_pm(c['FsL'], c['error'])}" for c in others))
    verdict = []
    if fit:
        verdict.append("slope a " + _verdict(fit["slope"], fit["slope_error"],
                                              THESIS["FsL_070"]))
        if fit.get("intercept") is not None:
            sig = abs(fit["intercept"]) / fit["intercept_error"]
            verdict.append(f"intercept {sig:.0f} sigma from 0: F_s L falls with L")
    largest = max(thesis_dwell or fsl, key=lambda c: c["L"])
    verdict.append(f"at L = {largest['L']:g}: "
                   + _verdict(largest["FsL"], largest["error"], THESIS["FsL_070"]))
    return ("| 9. F_s L against L (Table 4.3, Fig. 4.28) | 0.148 at phi = 0.70 (the slope of "
            "a linear fit F = a / L over L = 18, 24, 30) | " + "; ".join(text) + " | "
            + "; ".join(verdict) + f" | {command} |")


def _row_locality(loc: dict, command: str) -> str:
    """Row 9b: the largest L's fluid over the smallest's at the same F0 L, by stress class."""
    edges = loc["class_edges"]
    # (no "|" in a cell: the classes are named by the range of abs(sin 2 pi x / L))
    names = [f"s {edges[k]:g}-{min(edges[k + 1], 1.0):g}" for k in range(len(edges) - 1)]
    text, off = [], []
    for row in loc["comparison"]:
        if not row["both_fluid"]:
            text.append(f"F0 L = {row['FL']:g}: not fluid at both sizes")
            continue
        bits = []
        for q, label in LOCALITY_QUANTITIES.items():
            r, e = row[q]["ratio"], row[q]["error"]
            cls = [f"{names[k]} {r[k]:.2f} +- {e[k]:.2f}" for k in range(len(r))
                   if np.isfinite(r[k])]
            bits.append(f"{label} " + ", ".join(cls))
            off += [(f"{label} ({names[k]})", row["FL"], r[k], e[k]) for k in range(len(r))
                    if np.isfinite(r[k]) and abs(r[k] - 1.0) > 2.0 * e[k]]
        dv = row["delta_vy_over_L"]
        text.append(f"F0 L = {row['FL']:g}, L = {row['L'][1]:g} over L = {row['L'][0]:g}: "
                    + "; ".join(bits) + f"; Delta v_y / L {dv[0]:.3g} and {dv[1]:.3g}")
    verdict = ("every class mean the same within 2 sigma: the fluid is local" if not off else
               "not local beyond 2 sigma: " + ", ".join(
                   f"{label} x{r:.2f} at F0 L = {fl:g}" for label, fl, r, _ in off[:6]))
    return ("| 9b. locality behind F ~ 1/L (sec. 4.5) | at a fixed F0 L the same local stress, "
            "so (if the rheology is local) the same temperature, shear rate and bridges at every "
            f"L | {loc['runs'][0]['N']}..{loc['runs'][-1]['N']} disks, one seed, t = "
            f"{loc['duration']:g}, last window {loc['window']:g}; class means over the bins "
            "with s = abs(sin 2 pi x / L) in each range; " + "; ".join(text)
            + f" | {verdict} | {command} |")


def readme_rows(out: dict, parts: dict) -> list[str]:
    """One row per claim of the issue, from the parts' JSON (missing parts say so)."""
    rows = []

    def cmd(part):
        p = parts.get(part) or {}
        return f"`{p.get('command', 'python experiments/chapter4.py --parts ' + part)}` " \
               f"({p.get('setting', 'not run')}, {_wall_s(p) / 60:.0f} min)"

    ens = parts.get("ensemble")
    if ens:
        rel = [r for r in ens["relaxation_time"] if r is not None]
        rb = _rigid_body(ens)["solid_replicas"]
        com = [abs(r["com_vy_end"]) for r in rb]
        diff = [abs(r["mean_bin_difference"]) for r in rb]
        mom = [r["momentum_ratio"] for r in rb]
        rows.append("| 1. transient after switch-on (Figs. 4.2-4.6) | solid after Delta t_relax ~ "
                    "33-180; the solid drifts as a rigid body | relaxation "
                    + (f"{min(rel):.0f}-{max(rel):.0f} (median {np.median(rel):.0f}, "
                       f"{len(rel)} solid replicas)" if rel else "no solid replica")
                    + (f"; the solid drifts at a centre-of-mass speed {min(com):.2g}-"
                       f"{max(com):.2g} at the end while its first and central bins differ "
                       f"by <= {max(diff):.2g} on "
                       f"average over the late windows; momentum books: d v_cm/dt over the net "
                       f"drive force per mass = {np.median(mom):.3f} (median)" if rb else "")
                    + f" | as claimed | {cmd('ensemble')} |")
        fc = _as_bracket(ens.get("F_c"))
        half = _as_bracket((parts.get("dt") or {}).get("F_c"))
        rows.append("| 2. F_c from seeds x F0 switched on (Figs. 4.6-4.7) | 8.75e-3 (solid <= "
                    "8.5e-3, fluid >= 9e-3) | "
                    + (f"solid <= {fc['low']:.4g}, fluid >= {fc['high']:.4g} "
                       f"({ens['seeds']} seeds x {len(set(ens['amplitude']))} F0, N = "
                       f"{ens['N']}, dt = {ens['dt']:g})" if fc else "not bracketed")
                    + (f"; at dt/2: solid <= {half['low']:.4g}, fluid >= {half['high']:.4g}"
                       if half else "")
                    + " | " + (_verdict(fc["value"], fc["error"], THESIS["F_c"]) if fc else "-")
                    + f" | {cmd('ensemble')} |")
        eb = out.get("energy_balance")
        if eb and "power_mismatch_fluid_median" in eb:
            lr = eb.get("long_runs")
            long_text = "" if not lr else (
                f"; long runs (T = {lr['integration_time']:.0f}, {lr['fluid_replicas']} fluid "
                f"replicas): (W_in - W_out) / W_in median "
                f"{lr['relative_difference_fluid_median']:.2g}, max "
                f"{lr['relative_difference_fluid_max']:.2g}, equal to the change of stored "
                f"energy over W_in within the books residual <= "
                f"{lr['books_residual_fluid_max']:.2g}")
            verdict = ("books residual (integration error) "
                       f"{lr['books_residual_fluid_max'] / THESIS['energy_balance']:.2f}x the "
                       "thesis's figure over long runs; the integrated mismatch is the change "
                       "of stored energy (bounded, so it falls as 1 / T: eq. B.1's value needs "
                       "longer runs or includes it)" if lr else
                       "books residual "
                       f"{eb['books_residual_fluid_max'] / THESIS['energy_balance']:.1f}x "
                       "the thesis's figure; the power mismatch is not a steady-state quantity "
                       "over windows this short")
            rows.append("| 10. energy balance of fluid states (App. B) | 5.4e-4 | power "
                        f"injected vs dissipated: median {eb['power_mismatch_fluid_median']:.2g}"
                        f", max {eb['power_mismatch_fluid_max']:.2g} over {eb['replicas']} "
                        "fluid replicas (late windows of the ensemble; includes the change of "
                        "stored energy); books residual (integration error) <= "
                        f"{eb['books_residual_fluid_max']:.2g}{long_text} | {verdict} | "
                        f"{cmd('ensemble')}" + (f", {cmd('energy')}" if lr else "") + " |")
    dry = parts.get("dry")
    if dry:
        f = dry["fit"]
        t = dry["thesis_N"]
        rows.append("| 3. dry viscoelastic disks never solidify (Fig. 4.8) | Delta v_y = 9.24 "
                    f"F0^0.64 | {_pm(f['prefactor'], f['prefactor_error'])} F0^"
                    f"{_pm(f['exponent'], f['exponent_error'])} ({f['points']} steady points,"
                    f" F0 {min(np.asarray(dry['amplitude'])[dry['steady']]):g}-"
                    f"{max(dry['amplitude']):g}); at the thesis's N = "
                    f"{t['N']} in L = {t['L']:g}: "
                    + ", ".join(f"{r:.2f}" for r in t["ratio_to_thesis_law"])
                    + " x the thesis law"
                    + ("; the same N of unit disks (L = "
                       f"{dry['thesis_N_unit_disks']['L']:.1f}): " + ", ".join(
                           f"{r:.2f}" for r in dry["thesis_N_unit_disks"]["ratio_to_thesis_law"])
                       + " x" if "thesis_N_unit_disks" in dry else "")
                    + _dry_checks_text(out.get("dry_checks"))
                    + " | exponent "
                    + _verdict(f["exponent"], f["exponent_error"], 0.64)
                    + _dry_checks_verdict(out.get("dry_checks"))
                    + f" | {cmd('dry')}"
                    + (f", {cmd('dry_checks')}" if parts.get("dry_checks") else "") + " |")
    loop = parts.get("loop")
    if loop and loop.get("F_s"):
        fs, ff = loop["F_s"], loop.get("F_f")
        held = loop.get("longer_dwell", {})
        rows.append("| 4. hysteresis loop (Figs. 4.24-4.25) | F_s = (8.1 +- 0.1)e-3, F_f = "
                    "(1.25 +- 0.05)e-2, ratio 1.54 | "
                    f"F_s = {_pm(fs['value'], fs['error'])}"
                    + (f", F_f = {_pm(ff['value'], ff['error'])}, ratio "
                       f"{loop['F_f_over_F_s']:.2f}" if ff else
                       f"; no fluidization up to {np.max(loop['up']['values']):.4g} "
                       f"({len(loop['up']['values'])} plateaus; rupture rate in their last "
                       f"windows <= {np.max(loop['up']['rupture_rate']):.2g} per disk per unit "
                       f"time, bridges per disk {np.min(loop['up']['bridges_per_disk']):.3f}-"
                       f"{np.max(loop['up']['bridges_per_disk']):.3f})")
                    + f" (dwell {loop['dwell']:g}, steps {loop['down_step']:g} down / "
                    f"{loop['up_step']:g} up); longer dwell ("
                    + "; ".join(f"{k} at {v['F0']:.4g} for {v['dwell']:g}: "
                                f"{'held' if v['held'] else 'flipped'}"
                                for k, v in held.items()) + ") | F_s "
                    + _verdict(fs["value"], fs["error"], THESIS["F_s"], THESIS["F_s_error"])
                    + (", F_f " + _verdict(ff["value"], ff["error"], THESIS["F_f"],
                                           THESIS["F_f_error"]) if ff else
                       f", F_f > {np.max(loop['up']['values']) / THESIS['F_f']:.1f} x the "
                       "thesis's with this slow ramp (row 4b: F_f depends on the load step)")
                    + f" | {cmd('loop')} |")
    protos = out.get("F_f_by_protocol") or []
    if protos:
        def show(p):
            ff = p.get("F_f")
            return (f"{p['protocol']}: " + (f"{_pm(ff['value'], ff['error'])}" if ff else
                                            f"solid up to {p['solid_up_to']:.4g}"))
        rows.append("| 4b. F_f by protocol (is the solid's strength the protocol's?) | "
                    "F_f = (1.25 +- 0.05)e-2 (steps 2e-4, then 1e-3, dwell 1e3) | "
                    + "; ".join(show(p) for p in protos)
                    + " | the bigger the load step, the lower F_f: F_f is not a property of "
                    "the solid alone (see docs/design.md)" + _dt_check_text(out)
                    + _freeze_dwell_text(parts)
                    + f" | {cmd('fluidization')}, {cmd('thesis_ramp')}, {cmd('jump_dt')}, "
                    f"{cmd('freeze_dwell')}"
                    + (f", {cmd('thesis_ramp_dwell')}" if parts.get("thesis_ramp_dwell") else "")
                    + " |")
    tn = out.get("thesis_N")
    if tn:
        fd = parts.get("freeze_dwell") or {}
        trd = (parts.get("thesis_ramp_dwell") or {}).get("F_f")
        unit, between = "", ""
        if fd.get("solidify") and fd["solidify"][0]:
            b = _as_bracket(fd["solidify"][0])
            low, high = sorted((b["value"], tn["F_s"]["value"]))
            if low < THESIS["F_s"] < high:  # the two readings of the thesis's N bracket it
                between = (f" (unit disks {b['value'] / THESIS['F_s'] - 1:+.0%}: the thesis's "
                           "F_s lies between the two readings of its N)")
            unit = (f"; unit disks (N = {fd.get('N')}), same protocol: F_s = "
                    f"{_pm(b['value'], b['error'])}"
                    + (f", F_f = {_pm(trd['value'], trd['error'])}" if trd else ""))
        fs, ff = tn["F_s"], tn.get("F_f")
        rows.append(
            "| 4c. the thesis's N (disk size) | N = 506 in L = 18: F_s = (8.1 +- 0.1)e-3, F_f = "
            f"(1.25 +- 0.05)e-2 | N = {tn['N']} in L = {tn['L']:g} (mean diameter "
            f"{tn['mean_diameter']:.2f}; A, S_c, f_LB unscaled), down ramp by 2e-4 and the "
            f"thesis's up leg, dwell {tn['dwell']:g}, {tn['seeds']} seed(s): F_s = "
            f"{_pm(fs['value'], fs['error'])}, "
            + (f"F_f = {_pm(ff['value'], ff['error'])} (ratio {tn['F_f_over_F_s']:.2f}"
               + (f", {ff['seeds']} seed(s) melted" if tn.get("solid_up_to") else "")
               + "; by seed " + ", ".join(f"{b['value']:.4g}" for b in ff["brackets"]) + ")"
               + _seed_spread_text(tn.get("F_f_seed_spread"))
               if ff else "no seed melted")
            + "".join(f"; a seed solid up to {v:.4g}" for v in tn.get("solid_up_to") or [])
            + unit + " | F_s " + _verdict(fs["value"], fs["error"], THESIS["F_s"],
                                           THESIS["F_s_error"]) + between
            + (", F_f " + _verdict(ff["value"], ff["error"], THESIS["F_f"], THESIS["F_f_error"])
               + _single_seed_verdict(tn.get("F_f_seed_spread"))
               if ff else "") + f" | {cmd('thesis_n')}"
            + (f", {cmd('thesis_n_more')}" if parts.get("thesis_n_more") else "") + " |")
    prof = parts.get("profiles")
    if prof:
        c = prof["checks"]["replicas"]
        solid = [r for r in c if not r["fluid"]]
        fluid = [r for r in c if r["fluid"]]
        bits = [f"{'fluid' if r['fluid'] else 'solid'} F0 = {r['F0']:g}: S_xy sine amplitude "
                f"(+- {r['relative_error']:.1%}) "
                f"{r['ratio_to_eq_4_6']:.3f} x eq. 4.6, {r['ratio_to_momentum_balance']:.3f} x "
                "the integral of n F_y"
                + (f" ({r['ratio_to_momentum_balance_with_rate']:.3f} x that of n F_y - "
                   "d(rho U_y)/dt)" if "ratio_to_momentum_balance_with_rate" in r else "")
                for r in c]
        dv = (prof.get("by_window") or {}).get("delta_vy")
        if dv is not None:
            bits.append("Delta v_y by window " + "; ".join(
                ", ".join(f"{v:.3g}" for v in row) for row in dv))
        visc = [r["viscosity"].get("fit_vs_0.84_minus_phi") for r in fluid
                if "viscosity" in r]
        nb = [prof["bridges_per_disk"][k] for k, fl in enumerate(prof["fluid"]) if not fl]
        rows.append(f"| 5. profiles at L = {prof['L']:g} (Figs. 4.9-4.20) | solid: S_xy = n L F0 /"
                    " (2 pi) sin(2 pi x / L); ~4 bridges per disk; fluid: eta ~ (0.84 - phi)^-1"
                    " | " + "; ".join(bits)
                    + (f"; bridges per disk in the solid {nb[0]:.2f}" if nb else "")
                    + (f"; eta ~ (0.84 - phi)^({visc[0]['exponent']:.2f} +- "
                       f"{visc[0]['exponent_error']:.2f}) over {visc[0]['points']} bins"
                       if visc and visc[0] else "")
                    + " | solid S_xy "
                    + ", ".join(_verdict(r["ratio_to_eq_4_6"],
                                         r["ratio_to_eq_4_6"] * r["relative_error"], 1.0)
                                for r in solid)
                    + " from eq. 4.6; fluid S_xy "
                    + ", ".join(f"{r['ratio_to_momentum_balance'] - 1:+.0%}"
                                + (" (" + _verdict(r["ratio_to_momentum_balance_with_rate"],
                                                   r["ratio_to_momentum_balance_with_rate"]
                                                   * r["relative_error"], 1.0)
                                   + " with d(rho U_y)/dt)"
                                   if "ratio_to_momentum_balance_with_rate" in r else "")
                                for r in fluid)
                    + " from the momentum balance"
                    + (f"; viscosity exponent {visc[0]['exponent'] + 1:+.2f} from -1"
                       if visc and visc[0] else "")
                    + f" | {cmd('profiles')} |")
        sf = prof["stretched_bridge_fraction"]
        rows.append("| 6. stretched-bridge fraction (Fig. 4.22) | ~0.38 fluid, ~0.24 solid | "
                    + ", ".join(f"{'fluid' if fl else 'solid'} {_pm(v, e, 3)}" for v, e, fl in
                                zip(sf, prof["stretched_bridge_fraction_error"], prof["fluid"],
                                    strict=True))
                    + f" (L = {prof['L']:g}); counting only separations > 1e-3 (S_c / 10): "
                    + ", ".join(f"{'fluid' if fl else 'solid'} {v:.2f}" for v, fl in
                                zip(_stretched_beyond(prof)["0.001"], prof["fluid"],
                                    strict=True))
                    + " | fluid > solid as claimed; the magnitudes depend on the contact "
                    "tolerance (0 in ours)"
                    f" | {cmd('profiles')} |")
    vc = out.get("viscosity_collapse")
    if vc and vc.get("fit_vs_rho_c_minus_rho"):
        f, wt = vc["fit_vs_rho_c_minus_rho"], vc["with_temperature"]
        # the pooled fit's own error takes correlated neighbouring bins as independent: the
        # runs' spread is the larger, honest one
        err = max(f["exponent_error"], vc.get("exponent_error_from_runs") or 0.0)
        rows.append(
            f"| 5b. viscosity collapse at L = {vc['L']:g} (Fig. 4.20) | eta ~ (rho_c - rho)^-1 "
            "(a guide line), the local density dominating over T_G | pooled over "
            f"{vc['runs']} runs (phi = {', '.join(f'{p:.2f}' for p in vc['phi'])}; F0 = "
            f"{', '.join(f'{m:g}' for m in vc['fs_multiples'])} x F_s): exponent "
            f"{f['exponent']:.2f} +- {err:.2f} over {vc['points']} bins (runs alone: "
            + ", ".join(f"{e:.2f}" for e in vc["exponent_by_run"])
            + f"; mean {np.mean(vc['exponent_by_run']):.2f} +- "
            f"{vc['exponent_error_from_runs'] or 0.0:.2f}: within one run the slope is "
            "shallower, the runs' offsets steepen the pooled one"
            + f"); with T_G as a second variable eta ~ (rho_c - rho)^({wt['exponent_rho']:.2f}"
            f" +- {wt['exponent_rho_error']:.2f}) T_G^({wt['exponent_temperature']:.2f} +- "
            f"{wt['exponent_temperature_error']:.2f}), log scatter {wt['log_scatter']:.2f} "
            f"against {vc['log_scatter_rho_only']:.2f} with the density alone; Delta v_y "
            f"changed by <= {vc['steadiness']:.0%} between the last two windows | "
            + _verdict(f["exponent"], err, -1.0) + f" | {cmd('viscosity')} |")
    ph = parts.get("phase")
    if ph:
        bits = []
        for r in ph["rows"]:
            s_, f_ = r["solidify"], r["fluidize"]
            bits.append(f"phi {r['phi']:.3f}: F_s L = "
                        + (f"{s_[0]['value'] * ph['L']:.3f}" if s_[0] else "-")
                        + ", F_f L = " + (f"{f_[0]['value'] * ph['L']:.3f}" if f_[0] else "-")
                        + ", F_s L(S_c = 0.05) = "
                        + (f"{s_[1]['value'] * ph['L']:.3f}" if s_[1] else "-")
                        + ", F_f L(S_c = 0.05) = "
                        + (f"{f_[1]['value'] * ph['L']:.3f}" if f_[1] else "-"))
        rows.append("| 7. phase diagram (Fig. 4.26) | F_s, F_f rise toward RCP; the S_c = 0.05 "
                    "solidification line above the S_c = 0.01 fluidization line | "
                    + "; ".join(bits) + f" (L = {ph['L']:g}, one seed, up steps x "
                    f"{1 / SETTINGS.get(ph['setting'], {}).get('phase_factor', 1):.3f})"
                    " | " + _phase_verdict(ph) + f" | {cmd('phase')} |")
    rup = parts.get("rupture")
    if rup:
        xi = rup.get("xi_sweep")
        dwell_text = dwell_verdict = ""
        for rd in (parts.get("rupture_dwell") or {}, parts.get("rupture_dwell_thesis") or {}):
            xi2 = rd.get("xi_sweep")
            if not rd.get("F_s"):
                continue
            ratios = [f"{b['value'] / a['value']:.2f}" + (" (a lower bound)" if up else "")
                      for a, b, up in zip(rd["first_F_s"], rd["F_s"], rd["started_solid"],
                                          strict=True) if a and b]
            dwell_text += (f"; again with dwell {rd['dwell']:g} (against dwell "
                           f"{rd['first_dwell']:g}): F_s x " + ", ".join(ratios)
                           + (f", xi = {_pm(xi2['exponent'], xi2['exponent_error'])}" if xi2
                              else ""))
            if xi2:
                dwell_verdict += (f"; dwell {rd['dwell']:g}: " + _verdict(
                    xi2["exponent"], xi2["exponent_error"], 0.74, 0.03))
        rows.append("| 8. F_s ~ S_c^xi (Fig. 4.27) | xi = 0.74 +- 0.03 | "
                    + (f"xi = {_pm(xi['exponent'], xi['exponent_error'])} ({xi['points']} S_c "
                       "values, one batched ramp)" if xi else "fewer than 3 brackets")
                    + dwell_text + _statics_text(parts.get("statics"))
                    + " | " + (_verdict(xi["exponent"], xi["exponent_error"], 0.74, 0.03)
                               if xi else "-") + dwell_verdict
                    + _statics_verdict(parts.get("statics"))
                    + f" | {cmd('rupture')}"
                    + (f", {cmd('rupture_dwell')}" if parts.get("rupture_dwell") else "")
                    + (f", {cmd('rupture_dwell_thesis')}" if parts.get("rupture_dwell_thesis")
                       else "")
                    + (f", {cmd('statics')}" if parts.get("statics") else "") + " |")
    fsl = out.get("FsL_by_L") or []
    if fsl:
        rows.append(_row_sizes(out, fsl, cmd("sizes")))
    if out.get("locality"):
        rows.append(_row_locality(parts["locality"], cmd("locality")))
    # claim order; no cell may hold a "|" (it would split the Markdown cell)
    def order(row):
        label = row.split(".")[0].lstrip("| ")
        digits = label.rstrip("abcdefgh")
        return int(digits), label[len(digits):]

    rows = sorted(rows, key=order)
    assert all(r.count("|") == 6 for r in rows), [r for r in rows if r.count("|") != 6]
    return rows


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
    global FIGURES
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
    args.setting, s = _setting(args)
    FIGURES = args.out
    RESULTS.force = args.force
    if args.more_seeds and min(args.more_seeds) < s["thesis_n_seeds"]:  # before any part runs
        ap.error(f"--more-seeds: seeds below {s['thesis_n_seeds']} are thesis_n's")
    try:
        if not args.summary:
            for part in args.parts.split(","):
                if part not in PARTS:
                    ap.error(f"unknown part {part!r}; choose from {', '.join(PARTS)}")
            for part in args.parts.split(","):
                if args.resume and part not in RESUMABLE:
                    ap.error(f"--resume: part {part} cannot resume (only {', '.join(RESUMABLE)})")
                if not (args.resume and part in RESUMABLE):
                    RESULTS.check(_part_files(part))
            for part in args.parts.split(","):
                _log(f"part {part} ({args.setting})")
                globals()[f"part_{part}"](args, s)
        summary(args)
    except OutputExistsError as err:
        print(f"chapter4.py: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
