"""Parts dry (the viscoelastic dry control of eq. 4.3, Delta v_y = A F0^eta, Fig. 4.8, also at
the thesis's N = 506 in L = 18) and dry_checks (the prefactor's other candidate causes: seeds,
averaging window, the damping of eq. 4.3 scaled)."""

from __future__ import annotations

import math
import time

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax import driven_box as box
from wetjax import protocols

from .analysis import dry_checks_analysis, dry_fit
from .common import base_fields, command, finish_part, log_line, prepare, scaled, write_part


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
    prepared = prepare(s, range(s["dry_seeds"]))
    amp, lm, p_in, p_out, wall = _dry_run(args, s, prepared, s["dry_amplitudes"],
                                          s["dry_duration"], s["dry_late"])
    log_line(f"dry: {len(amp)} replicas in {wall:.0f} s")
    out = {**base_fields(s, prepared[0]), "setting": args.setting, "command": command(args, "dry"),
           "wall_s": wall, "amplitude": amp, "delta_vy": lm.mean, "delta_vy_error": lm.error,
           "power_injected": p_in.mean, "power_dissipated": p_out.mean,
           "thesis": {"prefactor": 9.24, "exponent": 0.64},
           "ratio_to_thesis_law": np.abs(lm.mean) / (9.24 * amp**0.64)}
    dry_fit(out)
    # the thesis's N = 506 in L = 18 at phi = 0.70: disks of mean diameter sqrt(282/506) = 0.75
    n_th = 506 * (s["L"] / 18.0) ** 2  # the thesis's number density (506 at L = 18)
    scale = math.sqrt(prepared[0].n / n_th)
    big = protocols.isochoric_box(s["phi"], s["L"] / scale, seed=0, dt=s["prep_dt"])
    shrunk = [scaled(big, scale)]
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
    write_part(args.out, "dry", out, _plot_dry(out))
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
    out = {"setting": args.setting, "command": command(args, "dry_checks"), "dt": s["dt"],
           "amplitude": amps, "duration": duration, "late": late, "cases": []}
    seeds = [0] + list(s["dry_check_seeds"])
    prepared = prepare(s, seeds)
    out.update(base_fields(s, prepared[0]))

    def case(label, kind, value, p, run_duration, run_late, damping=1.0):
        amp, lm, p_in, p_out, wall = _dry_run(args, s, [p], amps, run_duration, run_late,
                                              damping=damping)
        entry = {"label": label, "kind": kind, "value": value, "duration": run_duration,
                 "late": run_late, "damping": damping, "delta_vy": lm.mean,
                 "delta_vy_error": lm.error, "power_injected": p_in.mean,
                 "power_dissipated": p_out.mean, "wall_s": wall,
                 "ratio_to_thesis_law": np.abs(lm.mean) / (9.24 * amp**0.64)}
        out["cases"].append(entry)
        log_line(f"dry check {label}: Delta v_y {np.round(lm.mean, 4).tolist()}")
        write_part(args.out, "dry_checks", out)

    case("seed 0", "seed", 0, prepared[0], duration, late)
    for seed, p in zip(seeds[1:], prepared[1:], strict=True):
        case(f"seed {seed}", "seed", seed, p, duration, late)
    long_duration, long_late = s["dry_check_long"]
    case(f"seed 0, run {long_duration:g}, late {long_late:g}", "window", long_duration,
         prepared[0], long_duration, long_late)
    for damping in s["dry_check_dampings"]:
        case(f"seed 0, damping {damping:g}", "damping", damping, prepared[0], duration, late,
             damping=damping)
    out["analysis"] = dry_checks_analysis(out)
    return finish_part(args.out, "dry_checks", out, t0, _plot_dry_checks)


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
    if f is not None:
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

