"""figures/isochoric.json: the parts' JSON merged into the chapter's numbers (the issue's keys),
one group of them per function, in the order the file lists them. The current analysis rules
run on the stored points (the dry fit, the statics summary, the profiles' checks, the viscosity
collapse), in memory only: the parts' files are not rewritten."""

from __future__ import annotations

import numpy as np

from .analysis import (
    THESIS,
    THESIS_DWELL,
    as_bracket,
    dry_fit,
    fluidization_protocols,
    fsl_fit,
    mismatch_wandering,
    pooled_thesis_n,
    profile_checks,
    statics_summary,
    steadiness,
    stretched_beyond,
    thesis_n_more_runs,
    viscosity_collapse,
)
from .common import setting_values


def merge(parts: dict, full: bool) -> dict:
    """The summary of ``parts`` ({part: its JSON, or None where it has not run}); ``full``: the
    command ran with --full."""
    ens = parts["ensemble"] or {}
    out = {"phi": ens.get("phi"), "L": ens.get("L"), "N": ens.get("N"), "dt": ens.get("dt"),
           "setting": {p: (v or {}).get("setting") for p, v in parts.items()},
           "command": "python experiments/chapter4.py" + (" --full" if full else ""),
           "parts": sorted(p for p, v in parts.items() if v), "thesis": THESIS}
    merge_thresholds(out, parts)
    merge_dry(out, parts)
    merge_xi(out, parts)
    merge_sizes(out, parts)
    merge_energy(out, ens, parts)
    merge_profiles(out, parts)
    return out


def merge_thresholds(out: dict, parts: dict) -> None:
    """F_c (and at dt / 2), the loop's F_s and F_f, F_f by protocol, the thesis's N pooled over
    thesis_n and thesis_n_more, the time-step check of F_f, and the jump's F_f where the loop
    never melted the solid."""
    ens = parts["ensemble"] or {}
    out["F_c"] = as_bracket(ens.get("F_c"))
    if parts["dt"]:
        out["F_c_half_dt"] = as_bracket(parts["dt"].get("F_c"))
    loop = parts["loop"] or {}
    out["F_s"], out["F_f"] = loop.get("F_s"), loop.get("F_f")
    out["F_f_over_F_s"] = loop.get("F_f_over_F_s")
    flu = parts["fluidization"] or {}
    out["F_f_by_protocol"] = fluidization_protocols(
        loop, flu, [parts["thesis_ramp"] or {}, parts["thesis_ramp_dwell"] or {}])
    tn = pooled_thesis_n([parts["thesis_n"] or {},
                          *thesis_n_more_runs(parts["thesis_n_more"])])
    if tn.get("F_s"):
        out["thesis_N"] = {k: tn.get(k) for k in ("N", "L", "mean_diameter", "dwell", "seeds",
                                                  "F_s", "F_f", "F_f_over_F_s", "solid_up_to",
                                                  "F_f_seed_spread", "down_step")}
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


def merge_dry(out: dict, parts: dict) -> None:
    """The dry power law over its steady points (the current rule) and the prefactor's checks."""
    dry = parts["dry"] or {}
    if dry:
        dry_fit(dry)  # the current fit rule on the stored points, in memory only
    if dry and dry["fit"] is None:
        out["dry_exponent"] = {"value": None, "reason": dry["fit_reason"]}
    elif dry:
        out["dry_exponent"] = {"value": dry["fit"]["exponent"],
                               "error": dry["fit"]["exponent_error"],
                               "points": dry["fit"]["points"]}
        out["dry_prefactor"] = {"value": dry["fit"]["prefactor"],
                                "error": dry["fit"]["prefactor_error"]}
    checks = (parts["dry_checks"] or {}).get("analysis")
    if checks:
        out["dry_checks"] = {"amplitude": parts["dry_checks"]["amplitude"], **checks}


def merge_xi(out: dict, parts: dict) -> None:
    """xi from the S_c sweeps (each dwell) and from the quasi-static gradients."""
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
        statics_summary(stat)  # a stopped run's points count too
    out["xi_gradient"] = stat.get("xi_gradient")
    if stat.get("xi_secant") is not None:
        out["xi_statics_secant"] = stat["xi_secant"]


def merge_sizes(out: dict, parts: dict) -> None:
    """F_s L by L (one protocol), the dwell checks, the fit F_s = a / L over the thesis's dwell,
    and the locality comparison."""
    loop = parts["loop"] or {}
    sizes = parts["sizes"] or {}
    # one protocol for every L (the down ramp of the sizes part); the loop's F_s (another dwell
    # and step) only where the sizes part has no L = 18
    ran = setting_values(sizes.get("setting"))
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
        out["FsL_fit"] = fsl_fit(thesis_dwell)
    if (parts.get("locality") or {}).get("comparison"):
        out["locality"] = parts["locality"]["comparison"]


def merge_energy(out: dict, ens: dict, parts: dict) -> None:
    """The ensemble's power books of the fluid states and the long runs' energy balance."""
    out["energy_balance"] = ens.get("energy_balance")
    long = parts.get("energy") or {}
    if long.get("fluid_replicas"):
        out["energy_balance"] = {**(out["energy_balance"] or {}), "long_runs": {
            k: long[k] for k in ("fluid_replicas", "duration", "relative_difference_fluid_median",
                                 "relative_difference_fluid_max", "books_residual_fluid_max",
                                 "relative_difference", "stored_change_over_injected")}}
        out["energy_balance"]["long_runs"]["integration_time"] = (
            long["t_drive_on"] + long["duration"] - long["t_from"])
        out["energy_balance"]["long_runs"]["wandering"] = mismatch_wandering(long)


def merge_profiles(out: dict, parts: dict) -> None:
    """The profiles' stress checks and stretched-bridge fractions, the viscosity collapse and
    the phase diagram's rows."""
    prof = parts["profiles"] or {}
    if prof:
        prof["checks"] = profile_checks(prof)  # the current rules on the stored profiles
        out["profiles_checks"] = prof["checks"]
        out["stretched_bridge_fraction"] = {
            "F0": prof["amplitude"], "fluid": prof["fluid"],
            "value": prof["stretched_bridge_fraction"],
            "error": prof["stretched_bridge_fraction_error"]}
    if prof:
        out["stretched_bridge_fraction"]["beyond_tolerance"] = stretched_beyond(prof)
    visc = parts["viscosity"] or {}
    if visc.get("runs"):
        visc["runs"].sort(key=lambda r: r["phi"])  # a resumed run appended its phi values
        visc["collapse"] = viscosity_collapse(visc)  # the current fit on the stored points
        out["viscosity_collapse"] = {**(visc["collapse"] or {}), "L": visc["L"],
                                     "phi": [r["phi"] for r in visc["runs"]],
                                     "fs_multiples": visc["fs_multiples"],
                                     "steadiness": steadiness(visc)}
    if parts["phase"]:
        out["phase_diagram"] = parts["phase"]["rows"]
