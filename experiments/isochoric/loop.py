"""Parts loop (the hysteresis loop, Figs. 4.24-4.25), fluidization (the down ramp's solids
jumped and ramped up in steps of several sizes), thesis_ramp and thesis_ramp_dwell (the
thesis's own up leg), jump_dt (the solids jumped at several dt) and freeze_dwell (the down
ramp with the thesis's dwell): is F_f the solid's or the protocol's?"""

from __future__ import annotations

import math
import os
import time

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax import driven_box as box
from wetjax.io.results import OutputExistsError

from .analysis import THESIS, THESIS_UP, brackets_json, combine
from .common import (
    base_fields,
    box_scene,
    command,
    finish_part,
    log_line,
    part_files,
    prepare,
    resumable,
    write_part,
)
from .solids import freeze, solids_for, solids_path, stored_solids


def part_loop(args, s) -> dict:
    prepared = prepare(s, range(s["loop_seeds"]))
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
        log_line(f"loop {leg} F0 = {kept[(leg, k)][0]:.4g}: fluid {kept[(leg, k)][2]}")

    loop = box.hysteresis_loop(scene, state, params, down, dwell_steps, average,
                               up_step=s["loop_up_step"], up_plateaus=40,
                               progress=args.progress, on_plateau=on_plateau)
    wall = time.time() - t0
    out = {**base_fields(s, prepared[0]), "setting": args.setting, "command": command(args, "loop"),
           "wall_s": wall, "dwell": dwell, "down_step": s["loop_down_step"],
           "up_step": s["loop_up_step"], "solidify": brackets_json(loop.solidify),
           "fluidize": brackets_json(loop.fluidize)}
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
        out["F_s"] = combine(fs)
    if fs and ff:
        out["F_f"] = combine(ff)
        out["F_f_over_F_s"] = out["F_f"]["value"] / out["F_s"]["value"]
    # a longer dwell at the last fluid value of the way down and the last solid value of the
    # way up: do the phases hold?
    out["longer_dwell"] = _longer_dwell(args, s, scene, params, kept, average)
    out["wall_s"] = time.time() - t0
    write_part(args.out, "loop", out, _plot_loop(out))
    return out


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
        log_line(f"longer dwell {name} at {value:.4g}: held {out[name]['held']}")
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


def part_fluidization(args, s) -> dict:
    """Is F_f a property of the solid or of the protocol? The solids a down ramp (the loop's
    steps and dwell) leaves are jumped at once to each amplitude, and ramped up in steps of
    several sizes (the loop's up leg used 5e-4; the thesis 2e-4, then 1e-3)."""
    t0 = time.time()
    out = {"setting": args.setting, "command": command(args, "fluidization")}
    frozen = freeze(args, s, range(s["fluidization_seeds"]), out, "fluidization")
    if frozen is None:
        return finish_part(args.out, "fluidization", out, t0, _plot_fluidization)
    scene, params, average, dwell, down = frozen
    solid_at = out["solid_at"]
    jump_avg = box.box_average(s["dt"], s["jump_dwell"] / 2)
    jumps = box.jump_test(scene, down.state, params, s["jumps"],
                          box.steps_for(s["jump_dwell"], s["dt"], jump_avg.window), jump_avg,
                          progress=args.progress)
    out["jumps"] = {"amplitudes": jumps.amplitudes, "dwell": s["jump_dwell"],
                    "fluid": jumps.fluid, "delta_vy": jumps.delta_vy,
                    "ruptures_per_disk": jumps.ruptures, "brackets": brackets_json(jumps.brackets)}
    held = [b for b in jumps.brackets if b is not None]
    if held:
        out["F_f_jump"] = combine(held)
    log_line("jumps:", out["jumps"]["brackets"])
    write_part(args.out, "fluidization", out)
    starts = box.unbatch(down.state)[:s["step_seeds"]]
    steps = np.asarray(s["step_sizes"], float)
    out["ramps"] = {"step_sizes": steps, "dwell": s["loop_dwell"], "seeds": len(starts)}

    def log_up(k, partial):
        out["ramps"]["values"] = partial.values
        out["ramps"]["fluid"] = partial.fluid
        log_line(f"up plateau {k}: {np.asarray(partial.values[k])} {np.asarray(partial.fluid[k])}")
        write_part(args.out, "fluidization", out)

    up, brackets = box.step_ramps(scene, wj.replicate(scene, starts), params, solid_at, steps,
                                  s["step_plateaus"], dwell, average, progress=args.progress,
                                  on_plateau=log_up)
    out["ramps"]["brackets"] = [brackets_json(b) for b in brackets]
    out["ramps"]["delta_vy"] = [a.mean["delta_vy"][..., -1] for a in up.averages]
    out["ramps"]["ruptures_rate"] = [a.mean["rupture_rate"][..., -1] for a in up.averages]
    return finish_part(args.out, "fluidization", out, t0, _plot_fluidization)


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


def thesis_up_values(solid_at: float, top: float) -> np.ndarray:
    """The thesis's up leg (section 4.4, Figs. 4.24-4.25): steps of 2e-4 from the solid up to
    9e-3, then steps of 1e-3 (its 1.0e-2, 1.1e-2, ...) up to ``top``; empty where the solid
    lies at or above ``top``."""
    fine_step, until = THESIS_UP["fine_step"], THESIS_UP["fine_until"]
    coarse_step = THESIS_UP["coarse_step"]
    # the same tolerance as ramp_values: a start within 1e-9 step beyond ``until`` is on it
    fine = wj.ramp_values(solid_at + fine_step, until, fine_step) \
        if solid_at + fine_step <= until + 1e-9 * fine_step else np.zeros(0)
    first = max(THESIS_UP["coarse_from"],
                (math.floor(solid_at / coarse_step + 1e-9) + 1) * coarse_step)
    coarse = (wj.ramp_values(first, top, coarse_step)
              if first <= top + 1e-9 * coarse_step else np.zeros(0))
    return np.concatenate([fine, coarse])


def plateaus_so_far(k: int, partial) -> dict:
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
    out = {"setting": args.setting, "command": command(args, name)}
    if tag:  # solids another part froze (freeze_dwell): never refrozen here
        stored = stored_solids(s, args, tag=tag)
        if stored is None:
            raise OutputExistsError(f"no stored solids {solids_path(args.out, s['L'], tag)} at "
                                    "this setting: run --parts freeze_dwell first")
        out["solids"] = os.path.basename(solids_path(args.out, s["L"], tag))
    else:
        stored = solids_for(args, s, out, name, s["thesis_ramp_seeds"])
    if stored is None:
        return finish_part(args.out, name, out, t0, _plot_thesis_ramp)
    solid_at, solids = stored
    scene = box_scene(s["L"])
    params = wj.Params(dt=s["dt"], stiffness=1e3, capillary_force=1.0, rupture_separation=0.01,
                       drive_amplitude=solid_at)
    dwell = s["thesis_ramp_dwell"]
    average = box.box_average(s["dt"], dwell / 2)
    values = thesis_up_values(solid_at, s["thesis_ramp_top"])
    solids = solids[:s["thesis_ramp_seeds"]]  # the stored solids may be fewer than asked
    out.update({"L": s["L"], "solid_at": solid_at, "dwell": dwell, "planned": values,
                "seeds": len(solids)})
    if not values.size:
        out["error"] = (f"the solid at {solid_at:g} lies above the ramp's top "
                        f"{s['thesis_ramp_top']:g}: nothing to ramp")
        return finish_part(args.out, name, out, t0, _plot_thesis_ramp)

    def log(k, partial):
        out.update(plateaus_so_far(k, partial))
        log_line(f"thesis ramp F0 = {values[k]:.4g}: fluid {out['fluid'][-1]}")
        write_part(args.out, name, out)

    up = box.ramp_until(scene, wj.replicate(scene, solids), params,
                        values, box.steps_for(dwell, s["dt"], average.window), average,
                        fluid=True, progress=args.progress, on_plateau=log)
    brackets = box.first_flips(up, to_fluid=True, before=solid_at)
    out["brackets"] = brackets_json(brackets)
    held = [b for b in brackets if b is not None]
    if held:
        out["F_f"] = combine(held)
    return finish_part(args.out, name, out, t0, _plot_thesis_ramp)


def part_thesis_ramp_dwell(args, s) -> dict:
    """The thesis's up leg from the solids frozen with the thesis's dwell (``freeze_dwell``)."""
    return part_thesis_ramp(args, s, "thesis_ramp_dwell", f"_dwell{s['freeze_dwell']:g}")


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
    out = {"setting": args.setting, "command": command(args, "jump_dt")}
    earlier = resumable("jump_dt", args, s["L"]) if args.resume else None
    if earlier is not None:
        out = earlier
    stored = solids_for(args, s, out, "jump_dt", s["fluidization_seeds"])
    if stored is None:
        return finish_part(args.out, "jump_dt", out, t0, _plot_jump_dt)
    solid_at, solids = stored
    scene = box_scene(s["L"])
    params = wj.Params(stiffness=1e3, capillary_force=1.0, rupture_separation=0.01)
    state = wj.replicate(scene, solids)
    dwell = s["jump_dt_dwell"]
    if earlier is not None and (abs(earlier["solid_at"] - solid_at) > 1e-12
                                or earlier["amplitudes"] != s["jump_dt_amplitudes"]
                                or earlier["dwell"] != dwell):
        raise OutputExistsError(f"{part_files(args.out, 'jump_dt')[0]} is of other solids or "
                                "jumps: --force to start again")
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
        log_line(f"jump at dt = {dt:g}: fluid {res.fluid.tolist()}, ruptures per disk "
                 f"{np.round(res.ruptures, 3).tolist()}")
        write_part(args.out, "jump_dt", out)
    return finish_part(args.out, "jump_dt", out, t0, _plot_jump_dt)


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
    out = {"setting": args.setting, "command": command(args, "freeze_dwell")}
    d = s["freeze_dwell"]
    frozen = freeze(args, s, range(s["freeze_dwell_seeds"]), out, "freeze_dwell", dwell=d,
                    tag=f"_dwell{d:g}")
    if frozen is None:
        return finish_part(args.out, "freeze_dwell", out, t0, _plot_freeze_dwell)
    scene, params, _, _, down = frozen
    jump_time = s["freeze_dwell_jump_dwell"]
    jump_avg = box.box_average(s["dt"], jump_time / 2)
    jumps = box.jump_test(scene, down.state, params, s["freeze_dwell_jumps"],
                          box.steps_for(jump_time, s["dt"], jump_avg.window), jump_avg,
                          progress=args.progress)
    out["jumps"] = {"amplitudes": jumps.amplitudes, "dwell": jump_time, "fluid": jumps.fluid,
                    "delta_vy": jumps.delta_vy, "ruptures_per_disk": jumps.ruptures}
    log_line(f"jumps from the dwell-{d:g} solids: fluid {jumps.fluid.tolist()}, ruptures per disk "
             f"{np.round(jumps.ruptures, 3).tolist()}")
    return finish_part(args.out, "freeze_dwell", out, t0, _plot_freeze_dwell)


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

