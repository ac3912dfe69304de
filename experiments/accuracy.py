"""Accuracy study (thesis section 1.3.2, Fig. 1.7, and beyond).

    python experiments/accuracy.py            # quick setting (minutes on 2 cores)
    python experiments/accuracy.py --full     # full setting (longer runs, more dt, A up to 1e6)

Writes figures/accuracy_fig1_7.png, accuracy_work_precision.png, accuracy_stability.png, the
JSON of every plotted number (figures/accuracy.json, with the setting that made it) and the
time-step recommendation table, which it also writes into README.md between the dt-table markers.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import wetjax as wj  # noqa: E402

wj.enable_float64()
import reporting  # noqa: E402

from wetjax import configurations as scenes  # noqa: E402
from wetjax import stability  # noqa: E402
from wetjax.studies import accuracy  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIG = os.path.join(ROOT, "figures")
LAWS = {
    "schulz": "Schulz",
    "lennard_jones": "LJ",
    "nonlinear_spring": "non-linear spring",
    "hertz": "Hertz",
}
FRACTIONS = (1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)


def gas(n: int, bidisperse: bool, seed: int = 0, temperature: float = 0.1):
    particles, box = scenes.random_box(n, 0.3, bidisperse=bidisperse, seed=seed)
    return scenes.thermal_velocities(particles, temperature, seed=seed + 1), box


def guard_dt(scene, particles, params) -> float:
    return stability.max_stable_time_step(scene, particles, params)


def fig_1_7(cfg) -> dict:
    """Standard deviation of the total energy (per disk) against dt."""
    out = {}
    for law in LAWS:
        for bidisperse in (False, True):
            particles, box = gas(cfg["n"], bidisperse)
            scene = wj.Scene(box, repulsion=law)
            params = wj.Params(stiffness=1e3)
            safe = guard_dt(scene, particles, params.replace(dt=1e-4))
            rows = []
            for frac in cfg["fractions"]:
                tr = accuracy.energy_trace(
                    scene, particles, params.replace(dt=safe * frac), cfg["t_end"]
                )
                std = float(np.std(tr.total_energy) / cfg["n"]) if tr.stable else math.nan
                rows.append({"dt": tr.dt, "std_energy_per_disk": std, "stable": tr.stable})
            gamma, pref = accuracy.power_law_fit(
                [r["dt"] for r in rows], [r["std_energy_per_disk"] for r in rows]
            )
            key = f"{law}_{'B' if bidisperse else 'M'}"
            out[key] = {
                "law": law,
                "bidisperse": bidisperse,
                "guard_dt": safe,
                "rows": rows,
                "gamma": gamma,
                "prefactor": pref,
            }
            print(f"fig 1.7 {key}: gamma = {gamma:.2f}", flush=True)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for key, series in out.items():
        x = [r["dt"] for r in series["rows"]]
        y = [r["std_energy_per_disk"] for r in series["rows"]]
        ax.loglog(
            x,
            y,
            "o-" if series["bidisperse"] else "s--",
            label=f"{LAWS[series['law']]} {key[-1]}: $\\gamma$={series['gamma']:.2f}",
        )
    ax.set_xlabel("dt")
    ax.set_ylabel("std of total energy per disk")
    ax.set_title(f"Fig. 1.7: N = {cfg['n']} gas, Gear-5 ({cfg['setting']})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, os.path.join(FIG, "accuracy_fig1_7.png"), dpi=120)
    plt.close(fig)
    return out


def rms_distance(box, a, b) -> float:
    d = np.asarray(box.displacement(a, b))
    return float(np.sqrt(np.mean(np.sum(d * d, -1))))


def reference_cases(cfg):
    """The work-precision cases (each law, and Hertz with bridges) with their float64 Gear-5
    reference positions at t_traj: yields (key, scene, particles, box, params, guard dt,
    reference dt, reference positions, t)."""
    for law, bridges in [(law, None) for law in LAWS] + [("hertz", "minimal")]:
        particles, box = gas(cfg["n"], True, seed=5)
        base = wj.Scene(box, repulsion=law, bridges=bridges)
        params = wj.Params(stiffness=1e3, rupture_separation=0.01)
        safe = guard_dt(base, particles, params.replace(dt=1e-4))
        ref_dt = accuracy.dt_hitting(
            cfg["t_traj"], safe * cfg["fractions"][0] / cfg["reference_refinement"]
        )
        ref_pos, t_ref, _ = accuracy.final_positions(
            base, particles, params.replace(dt=ref_dt), cfg["t_traj"]
        )
        key = law + ("+bridges" if bridges else "")
        yield key, base, particles, box, params, safe, ref_dt, ref_pos, t_ref


def work_precision(cfg) -> dict:
    """Trajectory error at a fixed time and energy error against wall time, Gear-5 vs Verlet."""
    out = {}
    for key, base, particles, box, params, safe, ref_dt, ref_pos, t_ref in reference_cases(cfg):
        out[key] = {"guard_dt": safe, "reference_dt": ref_dt, "t": t_ref, "integrators": {}}
        for integrator in ("gear5", "verlet"):
            scene = base.with_(integrator=integrator)
            rows = []
            for frac in cfg["fractions"]:
                dt = accuracy.dt_hitting(t_ref, safe * frac)
                p = params.replace(dt=dt)
                try:
                    pos, _, wall = accuracy.final_positions(scene, particles, p, t_ref)
                    err = rms_distance(box, pos, ref_pos)
                except wj.UnstableRunError:
                    err, wall = math.nan, math.nan
                tr = accuracy.energy_trace(scene, particles, p, cfg["t_end"])
                e_err = tr.relative_error() if tr.stable else math.nan
                rows.append(
                    {
                        "dt": dt,
                        "trajectory_error": err,
                        "wall_seconds": wall,
                        "relative_energy_error": e_err,
                        "wall_seconds_energy_run": tr.wall_seconds,
                        "energy_run_steps": tr.steps,
                    }
                )
            order, _ = accuracy.power_law_fit(
                [r["dt"] for r in rows], [r["trajectory_error"] for r in rows]
            )
            e_order, e_pref = accuracy.power_law_fit(
                [r["dt"] for r in rows], [r["relative_energy_error"] for r in rows]
            )
            out[key]["integrators"][integrator] = {
                "rows": rows,
                "trajectory_order": order,
                "energy_order": e_order,
                "energy_prefactor": e_pref,
            }
            print(
                f"work-precision {key} {integrator}: trajectory order {order:.2f}, "
                f"energy order {e_order:.2f}",
                flush=True,
            )
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for key, case in out.items():
        for integrator, data in case["integrators"].items():
            w = [r["wall_seconds"] for r in data["rows"]]
            style = "o-" if integrator == "gear5" else "x--"
            axes[0].loglog(
                w, [r["trajectory_error"] for r in data["rows"]], style, label=f"{key} {integrator}"
            )
            axes[1].loglog(
                [r["wall_seconds_energy_run"] for r in data["rows"]],
                [r["relative_energy_error"] for r in data["rows"]],
                style,
                label=f"{key} {integrator}",
            )
    axes[0].set_xlabel("wall time to t (s)")
    axes[0].set_ylabel("RMS position error at t vs reference")
    axes[1].set_xlabel("wall time (s)")
    axes[1].set_ylabel("max relative energy error")
    axes[0].legend(fontsize=6)
    fig.suptitle(f"Work-precision, N = {cfg['n']} bidisperse gas ({cfg['setting']})")
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, os.path.join(FIG, "accuracy_work_precision.png"),
                                  dpi=120)
    plt.close(fig)
    return out


def two_disk_impact(speed: float):
    return wj.make_particles(
        [[3.0, 4.0], [4.2, 4.0]], 0.5, velocity=[[speed / 2, 0.0], [-speed / 2, 0.0]]
    )


def stability_cases(cfg) -> dict:
    """Largest stable dt against the guard's dt for stiff and extreme cases."""
    out = {"stiffness": [], "impacts": [], "small_rupture_length": [], "dense_packing": []}
    grid = cfg["stability_grid"]
    for law in ("nonlinear_spring", "hertz"):
        for stiffness in cfg["stiffnesses"]:
            particles, box = gas(cfg["n"], True, seed=7)
            scene = wj.Scene(box, repulsion=law)
            params = wj.Params(stiffness=stiffness, dt=1e-4)
            safe = guard_dt(scene, particles, params)
            best, rows = accuracy.largest_stable_dt(
                scene, particles, params, cfg["t_stability"], [safe * g for g in grid]
            )
            out["stiffness"].append(
                {
                    "law": law,
                    "stiffness": stiffness,
                    "guard_dt": safe,
                    "largest_stable_dt": best,
                    "rows": rows,
                }
            )
            print(
                f"stability {law} A={stiffness:g}: guard {safe:.3g}, largest stable {best}",
                flush=True,
            )
    for law in ("nonlinear_spring", "hertz"):
        for speed in cfg["impact_speeds"]:
            particles = two_disk_impact(speed)
            scene = wj.Scene(wj.PeriodicBox(8.0), repulsion=law)
            params = wj.Params(dt=1e-4)
            safe = guard_dt(scene, particles, params)
            best, rows = accuracy.largest_stable_dt(
                scene, particles, params, 3.0 / speed, [safe * g for g in grid]
            )
            out["impacts"].append(
                {
                    "law": law,
                    "relative_speed": speed,
                    "guard_dt": safe,
                    "largest_stable_dt": best,
                    "rows": rows,
                }
            )
            print(f"impact {law} v={speed:g}: guard {safe:.3g}, largest stable {best}", flush=True)
    # a packing near random close packing (grown to 0.84), slightly agitated
    dense, dbox = wj.protocols.dense_packing(cfg["n"], 0.84, seed=3)
    dense = scenes.thermal_velocities(dense, 1e-3, seed=4)
    for law in ("nonlinear_spring", "hertz"):
        scene = wj.Scene(dbox, repulsion=law)
        params = wj.Params(dt=1e-4)
        safe = guard_dt(scene, dense, params)
        best, rows = accuracy.largest_stable_dt(
            scene, dense, params, cfg["t_stability"], [safe * g for g in grid]
        )
        out["dense_packing"].append(
            {
                "law": law,
                "area_fraction": 0.84,
                "guard_dt": safe,
                "largest_stable_dt": best,
                "rows": rows,
            }
        )
        print(f"dense 0.84 {law}: guard {safe:.3g}, largest stable {best}", flush=True)
    # S_c = 1e-4 next to the equilibrium overlap (f_LB/eps)^2 = 1.6e-5 of the non-linear spring:
    # does the number of ruptures converge with dt?
    particles, box = gas(cfg["n"], True, seed=9, temperature=0.02)
    scene = wj.Scene(box, repulsion="nonlinear_spring", bridges="minimal")
    params = wj.Params(dt=1e-4, rupture_separation=1e-4)
    safe = guard_dt(scene, particles, params)
    for frac in cfg["fractions"]:
        s = wj.initial_state(scene, particles, params.replace(dt=safe * frac), check_dt=False)
        steps = accuracy.steps_for(cfg["t_stability"], safe * frac)
        res = wj.run(scene, s, params.replace(dt=safe * frac), steps, chunk_steps=accuracy.CHUNK)
        out["small_rupture_length"].append(
            {
                "dt": safe * frac,
                "steps": steps,
                "ruptures": int(res.state.books.bridges_ruptured),
                "formed": int(res.state.books.bridges_formed),
            }
        )
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for law in ("nonlinear_spring", "hertz"):
        for ax, group, x in ((axes[0], "stiffness", "stiffness"),
                             (axes[1], "impacts", "relative_speed")):
            rows = [r for r in out[group] if r["law"] == law]
            xs = [r[x] for r in rows]
            ax.loglog(xs, [r["guard_dt"] for r in rows], "--", label=f"{law} guard")
            ax.loglog(xs, [r["largest_stable_dt"] or np.nan for r in rows], "o-",
                      label=f"{law} measured")
    axes[0].set_xlabel("stiffness A")
    axes[0].set_ylabel("dt")
    axes[0].set_title("gas: largest stable dt")
    axes[1].set_xlabel("head-on relative speed")
    axes[1].set_title("two-disk impact: largest stable dt")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, os.path.join(FIG, "accuracy_stability.png"), dpi=120)
    plt.close(fig)
    return out


def dt_for_error(rows, target: float) -> tuple[float, str]:
    """dt at which the measured relative energy error reaches ``target``: log-log interpolation
    between measured points; "extrapolated" below the finest dt (slope of the two finest points);
    ">=" when even the largest measured dt (the guard's) is more accurate than the target."""
    pts = sorted(
        (r["dt"], r["relative_energy_error"])
        for r in rows
        if np.isfinite(r["relative_energy_error"]) and r["relative_energy_error"] > 0
    )
    if len(pts) < 2:
        return math.nan, "no contact in the run (error 0)"
    if pts[-1][1] <= target:
        return pts[-1][0], ">="
    for (d0, e0), (d1, e1) in zip(pts, pts[1:], strict=False):
        if e0 <= target <= e1:
            f = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(d0) + f * (math.log(d1) - math.log(d0))), "interpolated"
    (d0, e0), (d1, e1) = pts[0], pts[1]
    slope = (math.log(e1) - math.log(e0)) / (math.log(d1) - math.log(d0))
    if slope <= 0.2:
        return math.nan, "error does not fall with dt"
    return math.exp(math.log(d0) + (math.log(target) - math.log(e0)) / slope), "extrapolated"


def dt_table(cfg, work) -> list[dict]:
    """dt for a relative energy-book error of 1e-4 and 1e-6 per case (A = 1e3, Gear-5), with
    the measured cost per 1000 disk-steps and per 1000 disks and unit of simulated time."""
    rows = []
    for key, case in work.items():
        g = case["integrators"]["gear5"]
        fine = g["rows"][0]
        us_per_kds = fine["wall_seconds_energy_run"] / fine["energy_run_steps"] / cfg["n"] * 1e9
        row = {
            "case": key,
            "stiffness": 1e3,
            "energy_order": g["energy_order"],
            "guard_dt": case["guard_dt"],
            "cost_us_per_1000_disk_steps": us_per_kds,
        }
        for target in (1e-4, 1e-6):
            dt, how = dt_for_error(g["rows"], target)
            row[f"dt_for_{target:g}"] = dt
            row[f"dt_for_{target:g}_how"] = how
            row[f"cost_us_per_1000_disks_per_unit_time_{target:g}"] = us_per_kds / dt
        rows.append(row)
    return rows


def stiffness_table(cfg) -> list[dict]:
    """dt for energy errors 1e-4 / 1e-6 of the spring laws over the stiffness range. Each run
    lasts 1000 guard time steps (the same number of contact times at every A), Gear-5."""
    rows = []
    for law in ("nonlinear_spring", "hertz"):
        for stiffness in cfg["stiffnesses"]:
            particles, box = gas(cfg["n"], True, seed=5)
            scene = wj.Scene(box, repulsion=law)
            params = wj.Params(stiffness=stiffness)
            safe = guard_dt(scene, particles, params.replace(dt=1e-4))
            runs = []
            for frac in cfg["fractions"]:
                tr = accuracy.energy_trace(scene, particles, params.replace(dt=safe * frac),
                                           1000 * safe)
                runs.append({"dt": tr.dt, "relative_energy_error": tr.relative_error(),
                             "wall_seconds": tr.wall_seconds, "steps": tr.steps})
            row = {"case": law, "stiffness": stiffness, "guard_dt": safe, "rows": runs,
                   "t_end": 1000 * safe,
                   "cost_us_per_1000_disk_steps": runs[0]["wall_seconds"] / runs[0]["steps"]
                   / cfg["n"] * 1e9}
            for target in (1e-4, 1e-6):
                dt, how = dt_for_error(runs, target)
                row[f"dt_for_{target:g}"] = dt
                row[f"dt_for_{target:g}_how"] = how
                row[f"cost_us_per_1000_disks_per_unit_time_{target:g}"] = (
                    row["cost_us_per_1000_disk_steps"] / dt)
            rows.append(row)
            print(f"stiffness table {law} A={stiffness:g}: dt(1e-4) {row['dt_for_0.0001']:.3g}"
                  f" ({row['dt_for_0.0001_how']})", flush=True)
    return rows


def write_readme_table(rows, setting) -> str:
    def cell(r, target):
        dt, how = r[f"dt_for_{target:g}"], r[f"dt_for_{target:g}_how"]
        if not np.isfinite(dt):
            return how
        mark = {">=": ">= ", "extrapolated": "~", "interpolated": ""}[how]
        cost = r[f"cost_us_per_1000_disks_per_unit_time_{target:g}"]
        return f"{mark}{dt:.2g} ({cost / 1e3:.3g} ms)"

    lines = [
        f"Generated by `python experiments/accuracy.py` ({setting} setting): Gear-5, float64, "
        "N = 100 bidisperse gas (area fraction 0.3, kinetic energy 0.1 per disk), A = 1e3 "
        "unless stated. "
        "Error = max |E_kin + U - E_0 - (injected - dissipated)| / |E_0| over the run. In "
        "brackets: wall time per 1000 disks per unit of simulated time on this machine. "
        "'>=': the guard's dt is already that accurate; '~': extrapolated below the finest dt. "
        "Rows 'law, A = ...' come from the stiffness sweep (runs of 1000 guard steps).",
        "",
        "| case | guard dt | dt for error 1e-4 | dt for error 1e-6 | µs per 1000 disk-steps |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        # rows of the stiffness sweep carry their runs; the A = 1e3 work-precision rows do not
        name = f"{r['case']}, A = {r['stiffness']:g}" if "rows" in r else r["case"]
        lines.append(
            f"| {name} | {r['guard_dt']:.2g} | {cell(r, 1e-4)} | "
            f"{cell(r, 1e-6)} | {r['cost_us_per_1000_disk_steps']:.0f} |"
        )
    table = "\n".join(lines)
    _replace_block("dt-table", table)
    return table


def _replace_block(name: str, body: str) -> None:
    reporting.replace_readme_block(name, body)


def wall_to_reach(rows, key: str, target: float) -> float:
    """Wall time at which the error ``key`` first falls to ``target`` (log-log interpolation
    between measured points; nan if never reached)."""
    pts = sorted(
        (r["wall_seconds"], r[key])
        for r in rows
        if np.isfinite(r.get(key, np.nan)) and np.isfinite(r["wall_seconds"])
    )
    for (w0, e0), (w1, e1) in zip(pts, pts[1:], strict=False):
        if e1 <= target <= e0 and e0 > 0 and e1 > 0 and e0 != e1:
            f = (math.log(e0) - math.log(target)) / (math.log(e0) - math.log(e1))
            return math.exp(math.log(w0) + f * (math.log(w1) - math.log(w0)))
    if pts and pts[0][1] <= target:
        return pts[0][0]
    return math.nan


def write_readme_accuracy(result) -> None:
    if "work_precision" in result:
        result["dt_table"] = dt_table(result["config"], result["work_precision"])
        for row in result.get("stiffness_table", []):
            for target in (1e-4, 1e-6):
                dt, how = dt_for_error(row["rows"], target)
                row[f"dt_for_{target:g}"], row[f"dt_for_{target:g}_how"] = dt, how
                row[f"cost_us_per_1000_disks_per_unit_time_{target:g}"] = (
                    row["cost_us_per_1000_disk_steps"] / dt)
        write_readme_table(result["dt_table"] + result.get("stiffness_table", []),
                           result["setting"])
    lines = [
        f"Generated by `{result['command']}` ({result['setting']} setting); numbers in "
        "`figures/accuracy.json`, plots `figures/accuracy_*.png`.",
        "",
    ]
    if "fig_1_7" in result:
        lines += [
            "Fig. 1.7 (std of total energy ~ dt^gamma, N = 100 gas, Gear-5):",
            "",
            "| law | gamma monodisperse | gamma bidisperse |",
            "|---|---|---|",
        ]
        for law, name in LAWS.items():
            m, b = result["fig_1_7"][f"{law}_M"], result["fig_1_7"][f"{law}_B"]
            lines.append(f"| {name} | {m['gamma']:.2f} | {b['gamma']:.2f} |")
        lines.append("")
    if "work_precision" in result:
        lines += [
            "Work-precision (RMS position error at fixed t against a Gear-5 reference at "
            "dt/64 [full: dt/256]; wall time on compiled code, one process):",
            "",
            "| case | Gear-5 trajectory order | Verlet order | error level | wall to reach it: "
            "Gear-5 | Verlet | winner |",
            "|---|---|---|---|---|---|---|",
        ]
        for key, case in result["work_precision"].items():
            g, v = case["integrators"]["gear5"], case["integrators"]["verlet"]
            best = [
                min(
                    (
                        r["trajectory_error"]
                        for r in d["rows"]
                        if np.isfinite(r["trajectory_error"])
                    ),
                    default=np.nan,
                )
                for d in (g, v)
            ]
            target = 2.0 * max(best)  # an error level both integrators reach
            wg = wall_to_reach(g["rows"], "trajectory_error", target)
            wv = wall_to_reach(v["rows"], "trajectory_error", target)
            if np.isfinite(wg) and np.isfinite(wv):
                win = f"{'Gear-5' if wg < wv else 'Verlet'} ({max(wg, wv) / min(wg, wv):.1f}x)"
            else:
                win = "-"
            lines.append(
                f"| {key} | {g['trajectory_order']:.2f} | {v['trajectory_order']:.2f} "
                f"| {target:.2g} | {wg:.3g} s | {wv:.3g} s | {win} |"
            )
        lines.append("")
    if "stability" in result:
        lines += [
            "Largest stable dt (runs to t without failing and with < 5% energy drift, on "
            "a grid of multiples of the guard's dt) against the guard:",
            "",
            "| case | guard dt | largest stable dt | ratio |",
            "|---|---|---|---|",
        ]
        st = result["stability"]
        for r in st["stiffness"]:
            lines.append(_stab_row(f"{r['law']} gas, A = {r['stiffness']:g}", r))
        for r in st["impacts"]:
            lines.append(_stab_row(f"{r['law']} head-on impact, v = {r['relative_speed']:g}", r))
        for r in st.get("dense_packing", []):
            lines.append(_stab_row(f"{r['law']} packing at 0.84", r))
        lines.append("")
        if st["small_rupture_length"]:
            lines.append(
                "S_c = 1e-4 (wet non-linear-spring gas): ruptures by dt: "
                + ", ".join(
                    f"dt {r['dt']:.2g}: {r['ruptures']}" for r in st["small_rupture_length"]
                )
            )
    _replace_block("accuracy", "\n".join(lines))


def _stab_row(name, r) -> str:
    best = r["largest_stable_dt"]
    ratio = f"{best / r['guard_dt']:.0f}" if best else "< 1"
    return f"| {name} | {r['guard_dt']:.3g} | {best if best is None else f'{best:.3g}'} | {ratio} |"


def float32_study(cfg) -> dict:
    """What float32 and the mixed mode (float64 state, float32 pair arithmetic) cost in
    accuracy: Gear-5 trajectory error (against the float64 reference of the work-precision
    study) and relative energy error, against float64 at the same dt, for the guard's dt and a
    quarter of it."""
    out = {}
    for key, base, particles, box, params, safe, ref_dt, ref_pos, t_ref in reference_cases(cfg):
        rows = []
        for frac in (0.25, 1.0):
            dt = accuracy.dt_hitting(t_ref, safe * frac)
            p = params.replace(dt=dt)
            row = {"dt": dt, "fraction_of_guard_dt": frac}
            for dtype in ("float64", "float32", "mixed"):
                scene = base.with_(dtype=dtype)
                pos, _, wall = accuracy.final_positions(scene, particles, p, t_ref)
                tr = accuracy.energy_trace(scene, particles, p, cfg["t_end"])
                row[dtype] = {
                    "trajectory_error": rms_distance(box, np.asarray(pos, np.float64), ref_pos),
                    "relative_energy_error": tr.relative_error() if tr.stable else math.nan,
                    "wall_seconds": wall,
                }
            rows.append(row)
            print(key, frac, row, flush=True)
        out[key] = {"reference_dt": ref_dt, "t": t_ref, "rows": rows}
    return out


def write_readme_float32(result) -> None:
    study = result.get("float32")
    if not study:
        return
    lines = [f"Generated by `python experiments/accuracy.py --only float32` ({result['setting']} "
             "setting; N = 100 bidisperse gas, Gear-5, errors against the float64 reference at "
             "a quarter of the smallest dt; numbers in `figures/accuracy.json`):", "",
             "| case | dt / guard dt | trajectory error float64 | float32 | mixed | energy error "
             "float64 | float32 | mixed |", "|---|---|---|---|---|---|---|---|"]
    for key, data in study.items():
        for r in data["rows"]:
            modes = [r[m] if m in r else None for m in ("float64", "float32", "mixed")]

            def cells(field, modes=modes):
                return " | ".join("-" if m is None else f"{m[field]:.2g}" for m in modes)
            lines.append(f"| {key} | {r['fraction_of_guard_dt']:g} | "
                         f"{cells('trajectory_error')} | {cells('relative_energy_error')} |")
    reporting.replace_readme_block("accuracy-float32", "\n".join(lines),
                                   title="float32 against float64")


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true")
    reporting.add_force(ap)
    ap.add_argument("--only", choices=("fig", "work", "stability", "stiffness", "float32",
                                       "readme"),
                    default=None)
    args = ap.parse_args(argv)
    reporting.RESULTS.force = args.force
    if args.full:
        cfg = {
            "setting": "full",
            "n": 100,
            "t_end": 20.0,
            "t_traj": 5.0,
            "fractions": (1 / 32,) + FRACTIONS,
            "reference_refinement": 8,
            "stiffnesses": (1e2, 1e3, 1e4, 1e5, 1e6),
            "impact_speeds": (1.0, 10.0, 100.0),
            "stability_grid": (0.5, 1, 2, 4, 8, 16, 32),
            "t_stability": 5.0,
        }
    else:
        cfg = {
            "setting": "quick",
            "n": 100,
            "t_end": 2.0,
            "t_traj": 2.5,
            "fractions": FRACTIONS,
            "reference_refinement": 4,
            "stiffnesses": (1e2, 1e3, 1e4, 1e6),
            "impact_speeds": (1.0, 10.0),
            "stability_grid": (1, 2, 4, 8, 16),
            "t_stability": 1.0,
        }
    os.makedirs(FIG, exist_ok=True)
    path = os.path.join(FIG, "accuracy.json")
    result = json.load(open(path)) if os.path.exists(path) and args.only else {}
    if args.only == "readme":
        write_readme_accuracy(result)
        return 0
    figures = {"fig": "accuracy_fig1_7.png", "work": "accuracy_work_precision.png",
               "stability": "accuracy_stability.png"}
    reporting.RESULTS.check(path, [os.path.join(FIG, f) for k, f in figures.items()
                                   if args.only in (None, k)])
    result.update(
        {
            "setting": cfg["setting"],
            "config": {k: v for k, v in cfg.items()},
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, JAX CPU",
            "command": "python experiments/accuracy.py" + (" --full" if args.full else ""),
            "guard_max_omega_dt": stability.MAX_OMEGA_DT,
        }
    )
    if args.only in (None, "fig"):
        result["fig_1_7"] = fig_1_7(cfg)
    if args.only in (None, "work"):
        result["work_precision"] = work_precision(cfg)
        result["dt_table"] = dt_table(cfg, result["work_precision"])
        print(write_readme_table(result["dt_table"], cfg["setting"]))
    if args.only in (None, "stability"):
        result["stability"] = stability_cases(cfg)
    if args.only in (None, "stiffness"):
        result["stiffness_table"] = stiffness_table(cfg)
    if args.only in (None, "float32"):
        result["float32"] = float32_study(cfg)
        write_readme_float32(result)
    reporting.RESULTS.write_json(path, result, default=float)
    write_readme_accuracy(result)
    return 0


def main(argv=None) -> int:
    return reporting.exit_code(lambda: _main(argv), "accuracy.py")


if __name__ == "__main__":
    sys.exit(main())
