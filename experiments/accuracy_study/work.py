"""Parts work and float32: the trajectory error at a fixed time and the energy error against
wall time, Gear-5 against Verlet (work-precision), and what float32 and the mixed mode cost in
accuracy against float64."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax.studies import accuracy

from .common import reference_cases, rms_distance, save_figure
from .tables import write_readme_float32, write_readme_table
from .time_steps import dt_table


def integrator_rows(cfg, scene, particles, box, params, safe, ref_pos, t_ref) -> list[dict]:
    """One integrator of one case: per fraction of the guard's dt, the trajectory error at
    t_ref against the reference, its wall time, and the energy run's relative error."""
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
    return rows


def work_precision(cfg) -> dict:
    """Trajectory error at a fixed time and energy error against wall time, Gear-5 vs Verlet."""
    out = {}
    for key, base, particles, box, params, safe, ref_dt, ref_pos, t_ref in reference_cases(cfg):
        out[key] = {"guard_dt": safe, "reference_dt": ref_dt, "t": t_ref, "integrators": {}}
        for integrator in ("gear5", "verlet"):
            scene = base.with_(integrator=integrator)
            rows = integrator_rows(cfg, scene, particles, box, params, safe, ref_pos, t_ref)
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
    plot_work_precision(out, cfg)
    return out


def plot_work_precision(out: dict, cfg) -> None:
    """figures/accuracy_work_precision.png."""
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
    save_figure(fig, "accuracy_work_precision.png")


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


def part_work(cfg, result: dict) -> None:
    result["work_precision"] = work_precision(cfg)
    result["dt_table"] = dt_table(cfg, result["work_precision"])
    print(write_readme_table(result["dt_table"], cfg["setting"]))


def part_float32(cfg, result: dict) -> None:
    result["float32"] = float32_study(cfg)
    write_readme_float32(result)
