"""Parts statics (claim 8 by gradients: the stored solids loaded quasi-statically, threshold,
mechanism, implicit d ln F / d ln S_c) and vibration (does the integrator heat or cool the
undamped solid, at several dt?)."""

from __future__ import annotations

import time

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax import driven_box as box
from wetjax.io.results import OutputExistsError

from .analysis import jsonable, statics_summary
from .common import box_scene, command, finish_part, log_line, part_files, resumable, write_part
from .solids import solids_for


def part_statics(args, s) -> dict:
    """Claim 8 by gradients: the down ramp's solids loaded quasi-statically by the cosine drive
    (bridges and structure as the dynamics left them) at several S_c: the threshold, its
    mechanism, the implicit d ln F / d ln S_c, and the secant slope over the S_c grid."""
    t0 = time.time()
    out = {"setting": args.setting, "command": command(args, "statics")}
    L = s["statics_L"]
    earlier = resumable("statics", args, L) if args.resume else None
    stored = solids_for(args, s, out if earlier is None else {}, "statics", s["statics_seeds"], L)
    if stored is None:
        return finish_part(args.out, "statics", out, t0, _plot_statics)
    solid_at, solids = stored
    if earlier is not None:
        if abs(earlier.get("solid_at", -1) - solid_at) > 1e-12:
            raise OutputExistsError(f"{part_files(args.out, 'statics')[0]} is of other solids "
                                    f"(frozen at {earlier.get('solid_at')}, stored ones at "
                                    f"{solid_at}): --force to start again")
        out = earlier
    scene = box_scene(L)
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
                             bracket=jsonable(res.brackets[0]))
            point["wall_s"] = time.time() - t1
            out["points"].append(point)
            log_line(f"statics seed {r}, S_c = {scs[k]:g}: {point}")
            write_part(args.out, "statics", out)
    statics_summary(out)
    return finish_part(args.out, "statics", out, t0, _plot_statics)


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
    out = {"setting": args.setting, "command": command(args, "vibration")}
    stored = solids_for(args, s, out, "vibration", s["statics_seeds"])
    if stored is None:
        return finish_part(args.out, "vibration", out, t0, _plot_vibration)
    solid_at, solids = stored
    scene = box_scene(s["L"])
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
        log_line(f"vibration dt = {dt:g}: T {temp[:, 0]} -> {temp[:, -1]}, ruptures {broken}")
        write_part(args.out, "vibration", out)
    return finish_part(args.out, "vibration", out, t0, _plot_vibration)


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

