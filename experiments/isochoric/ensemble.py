"""Parts ensemble (seeds x F0 switched on from rest: the transient, F_c, the stretched-bridge
fraction and the fluid states' power books), dt (the same around F_c at dt / 2) and energy
(the energy balance of long fluid runs, App. B)."""

from __future__ import annotations

import time

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax import driven_box as box

from .analysis import THESIS, cubic_branch, jsonable, relaxation_times, rigid_body
from .common import base_fields, command, finish_part, log_line, prepare, write_part


def part_ensemble(args, s, dt=None, amplitudes=None, seeds=None, name="ensemble") -> dict:
    dt = dt or s["dt"]
    amplitudes = amplitudes or s["ensemble_amplitudes"]
    prepared = prepare(s, range(seeds or s["seeds"]))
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
    log_line(f"{name}: {len(ens.amplitude)} replicas x {s['ensemble_duration']:g} in {wall:.0f} s")
    a = ens.averages
    out = {**base_fields(s, prepared[0]), "dt": dt, "setting": args.setting,
           "command": command(args, name), "wall_s": wall, "seeds": len(prepared),
           "t_drive_on": t2,
           "late_from": ens.t_from, "amplitude": ens.amplitude, "seed": ens.seed,
           "delta_vy": ens.delta_vy, "delta_vy_error": ens.delta_vy_error, "fluid": ens.fluid,
           "criterion": box.CRITERION._asdict()}
    try:
        out["F_c"] = jsonable(box.solidification_bracket(ens.amplitude, ens.fluid))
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
    out["rigid_body"] = rigid_body(out)
    out["relaxation_time"] = relaxation_times(mid, a.mean["delta_vy"], ens.fluid, t2)
    fit = cubic_branch(ens)
    if fit:
        out["fluid_branch_fit"] = fit
    write_part(args.out, name, out, _plot_ensemble(out))
    return out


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


def part_dt(args, s) -> dict:
    half = s["dt"] / 2
    return part_ensemble(args, s, dt=half, amplitudes=s["dt_amplitudes"], seeds=s["dt_seeds"],
                         name="dt")


def part_energy(args, s) -> dict:
    """Claim 10 (App. B) over long fluid runs: the relative difference of the energy injected
    and dissipated from ``energy_from`` after switch-on to the end, (W_in - W_out) / W_in
    (the thesis's eq. B.1), its decay with the integration time (the change of stored energy is
    bounded, so a steady state's difference falls as 1 / T), and the books' residual
    (E - E_a - (W_in - W_out), the integration error alone)."""
    t0 = time.time()
    prepared = prepare(s, range(s["energy_seeds"]))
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
    out = {**base_fields(s, prepared[0]), "setting": args.setting,
           "command": command(args, "energy"), "amplitude": ens.amplitude, "seed": ens.seed,
           "fluid": ens.fluid,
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
    return finish_part(args.out, "energy", out, t0, _plot_energy)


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

