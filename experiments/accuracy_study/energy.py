"""Part fig: thesis Fig. 1.7, the standard deviation of the total energy per disk against dt
for each force law in a monodisperse and a bidisperse gas."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax.studies import accuracy

from .common import LAWS, gas, guard_dt, save_figure


def energy_series(cfg, law: str, bidisperse: bool) -> dict:
    """One law in one gas: the energy's spread at each fraction of the guard's dt and the
    fitted power law std ~ dt^gamma."""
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
    return {
        "law": law,
        "bidisperse": bidisperse,
        "guard_dt": safe,
        "rows": rows,
        "gamma": gamma,
        "prefactor": pref,
    }


def fig_1_7(cfg) -> dict:
    """Standard deviation of the total energy (per disk) against dt."""
    out = {}
    for law in LAWS:
        for bidisperse in (False, True):
            key = f"{law}_{'B' if bidisperse else 'M'}"
            out[key] = energy_series(cfg, law, bidisperse)
            print(f"fig 1.7 {key}: gamma = {out[key]['gamma']:.2f}", flush=True)
    plot_fig_1_7(out, cfg)
    return out


def plot_fig_1_7(out: dict, cfg) -> None:
    """figures/accuracy_fig1_7.png."""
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
    save_figure(fig, "accuracy_fig1_7.png")


def part_fig(cfg, result: dict) -> None:
    result["fig_1_7"] = fig_1_7(cfg)
