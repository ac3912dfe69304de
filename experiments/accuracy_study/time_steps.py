"""Part stiffness and the time-step recommendations: the dt for a relative energy-book error
of 1e-4 and 1e-6 per work-precision case (A = 1e3) and per spring law over the stiffness
range, with the measured cost."""

from __future__ import annotations

import wetjax as wj
from wetjax.studies import accuracy

from .analysis import add_time_steps
from .common import gas, guard_dt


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
        add_time_steps(row, g["rows"])
        rows.append(row)
    return rows


def stiffness_row(cfg, law: str, stiffness: float) -> dict:
    """One spring law at one stiffness: runs of 1000 guard time steps at each fraction of the
    guard's dt, and the dt for each target error."""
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
    add_time_steps(row, runs)
    return row


def stiffness_table(cfg) -> list[dict]:
    """dt for energy errors 1e-4 / 1e-6 of the spring laws over the stiffness range. Each run
    lasts 1000 guard time steps (the same number of contact times at every A), Gear-5."""
    rows = []
    for law in ("nonlinear_spring", "hertz"):
        for stiffness in cfg["stiffnesses"]:
            row = stiffness_row(cfg, law, stiffness)
            rows.append(row)
            print(f"stiffness table {law} A={stiffness:g}: dt(1e-4) {row['dt_for_0.0001']:.3g}"
                  f" ({row['dt_for_0.0001_how']})", flush=True)
    return rows


def part_stiffness(cfg, result: dict) -> None:
    result["stiffness_table"] = stiffness_table(cfg)
