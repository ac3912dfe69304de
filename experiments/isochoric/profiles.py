"""Parts profiles (L = 40, a solid and a fluid: profiles along x, eq. 4.6, the momentum
balance, viscosity against area fraction, force distributions; Figs. 4.9-4.23) and viscosity
(the collapse of Fig. 4.20 over several phi and amplitudes); ``profile_run``, the batched run
behind both and the locality part."""

from __future__ import annotations

import time

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax import driven_box as box
from wetjax.io.results import OutputExistsError

from .analysis import profile_checks, viscosity_collapse, viscosity_points
from .common import (
    base_fields,
    command,
    finish_part,
    fs_guess,
    log_line,
    prepare,
    resumable,
    write_part,
)

PROFILE_QUANTITIES = (*box.SCALARS, "profile_velocity", "profile_area_fraction",
                      "profile_temperature", "profile_bridges", "profile_rupture_rate",
                      "profile_stress", "profile_shear_rate", "profile_count",
                      "profile_contacts")


def profile_run(args, s, prepared, amps, duration: float, window: float,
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
    out = {**base_fields(s, prepared), "wall_s": wall, "amplitude": amps, "fluid": fluid,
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
    out["checks"] = profile_checks(out)
    return out


def part_profiles(args, s) -> dict:
    prepared = prepare(s, [0], width=s["profiles_L"])[0]
    hist = (wj.Histogram("bridges_per_disk"), wj.Histogram("repulsive_force", 40, (0.0, 4.0)),
            wj.Histogram("bridge_force", 20, (0.0, 1.0)),
            wj.Histogram("bridge_separation", 20, (0.0, 0.01)),
            wj.Histogram("bridges_vs_area_fraction", 20, (0.4, 0.9)),
            wj.Histogram("strongest_force_position"))
    run = profile_run(args, s, prepared, s["profiles_amplitudes"], s["profiles_duration"],
                      s["profiles_window"], hist)
    out = {"setting": args.setting, "command": command(args, "profiles"), **run}
    write_part(args.out, "profiles", out, _plot_profiles(out))
    return out


def part_viscosity(args, s) -> dict:
    """Fig. 4.20: the local viscosity of the steady fluid, eta = |S_xy| / |dv_y/dx| per bin,
    collapsed over several total area fractions and amplitudes (multiples of each phi's F_s at
    this L, from the phase diagram's F_s L), against rho_c - rho with rho_c = 0.84; the thesis
    draws eta ~ (rho_c - rho)^-1 as a guide line. Each phi is one batched run of its amplitudes;
    the file is written after each phi (a stopped run keeps what it measured; ``--resume`` keeps
    the stored phi values and runs the settings' others)."""
    L = s["viscosity_L"]
    earlier = resumable("viscosity", args, L) if args.resume else None
    out = {"setting": args.setting, "command": command(args, "viscosity"), "L": L, "dt": s["dt"],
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
        prepared = prepare(s, [0], width=L, phi=phi)[0]
        fs = fs_guess(phi) / L
        amps = fs * np.asarray(s["viscosity_multiples"], float)
        run = profile_run(args, s, prepared, amps, s["viscosity_duration"],
                          s["viscosity_window"])
        log_line(f"viscosity phi {phi}: fluid {run['fluid']}, Delta v_y by window "
                 f"{np.round(np.asarray(run['by_window']['delta_vy']), 3).tolist()} "
                 f"({run['wall_s']:.0f} s)")
        keep = {k: run[k] for k in ("phi", "N", "amplitude", "fluid", "wall_s", "window",
                                    "by_window", "checks", "delta_vy", "delta_vy_error")}
        keep["F_s_estimate"] = fs
        keep["target_phi"] = phi
        out["runs"].append(keep)
        out["runs"].sort(key=lambda r: r["phi"])
        out["collapse"] = viscosity_collapse(out)
        write_part(args.out, "viscosity", out)
    return finish_part(args.out, "viscosity", out, t0, _plot_viscosity)


def _plot_viscosity(out) -> plt.Figure:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    pts = viscosity_points(out)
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

