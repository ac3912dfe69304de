"""Part stability: the largest stable dt against the guard's dt for stiff and extreme cases
(stiff gases, head-on impacts, a dense packing) and whether the ruptures of a very short
rupture length converge with dt."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax import configurations as scenes
from wetjax.studies import accuracy

from .common import gas, guard_dt, save_figure, two_disk_impact

SPRING_LAWS = ("nonlinear_spring", "hertz")


def largest_stable(cfg, scene, particles, params, t_end) -> tuple[float, float | None, list]:
    """The guard's dt, and the largest dt on the grid of its multiples that runs to ``t_end``
    (with the measured rows)."""
    safe = guard_dt(scene, particles, params)
    best, rows = accuracy.largest_stable_dt(
        scene, particles, params, t_end, [safe * g for g in cfg["stability_grid"]]
    )
    return safe, best, rows


def _limit_row(law: str, safe: float, best, rows: list, **case) -> dict:
    """One case of the stability study: the law, what the case varies, the guard's dt, the
    largest stable dt and the measured rows (the JSON's key order)."""
    return {"law": law, **case, "guard_dt": safe, "largest_stable_dt": best, "rows": rows}


def stiffness_limits(cfg) -> list[dict]:
    """A bidisperse gas at each stiffness A, per spring law."""
    out = []
    for law in SPRING_LAWS:
        for stiffness in cfg["stiffnesses"]:
            particles, box = gas(cfg["n"], True, seed=7)
            scene = wj.Scene(box, repulsion=law)
            params = wj.Params(stiffness=stiffness, dt=1e-4)
            safe, best, rows = largest_stable(cfg, scene, particles, params, cfg["t_stability"])
            out.append(_limit_row(law, safe, best, rows, stiffness=stiffness))
            print(
                f"stability {law} A={stiffness:g}: guard {safe:.3g}, largest stable {best}",
                flush=True,
            )
    return out


def impact_limits(cfg) -> list[dict]:
    """Two disks meeting head-on at each relative speed, per spring law."""
    out = []
    for law in SPRING_LAWS:
        for speed in cfg["impact_speeds"]:
            particles = two_disk_impact(speed)
            scene = wj.Scene(wj.PeriodicBox(8.0), repulsion=law)
            params = wj.Params(dt=1e-4)
            safe, best, rows = largest_stable(cfg, scene, particles, params, 3.0 / speed)
            out.append(_limit_row(law, safe, best, rows, relative_speed=speed))
            print(f"impact {law} v={speed:g}: guard {safe:.3g}, largest stable {best}", flush=True)
    return out


def dense_limits(cfg) -> list[dict]:
    """A packing near random close packing (grown to 0.84), slightly agitated."""
    dense, dbox = wj.protocols.dense_packing(cfg["n"], 0.84, seed=3)
    dense = scenes.thermal_velocities(dense, 1e-3, seed=4)
    out = []
    for law in SPRING_LAWS:
        scene = wj.Scene(dbox, repulsion=law)
        params = wj.Params(dt=1e-4)
        safe, best, rows = largest_stable(cfg, scene, dense, params, cfg["t_stability"])
        out.append(_limit_row(law, safe, best, rows, area_fraction=0.84))
        print(f"dense 0.84 {law}: guard {safe:.3g}, largest stable {best}", flush=True)
    return out


def small_rupture_length(cfg) -> list[dict]:
    """S_c = 1e-4 next to the equilibrium overlap (f_LB/eps)^2 = 1.6e-5 of the non-linear
    spring: does the number of ruptures converge with dt?"""
    particles, box = gas(cfg["n"], True, seed=9, temperature=0.02)
    scene = wj.Scene(box, repulsion="nonlinear_spring", bridges="minimal")
    params = wj.Params(dt=1e-4, rupture_separation=1e-4)
    safe = guard_dt(scene, particles, params)
    out = []
    for frac in cfg["fractions"]:
        s = wj.initial_state(scene, particles, params.replace(dt=safe * frac), check_dt=False)
        steps = accuracy.steps_for(cfg["t_stability"], safe * frac)
        res = wj.run(scene, s, params.replace(dt=safe * frac), steps, chunk_steps=accuracy.CHUNK)
        out.append(
            {
                "dt": safe * frac,
                "steps": steps,
                "ruptures": int(res.state.books.bridges_ruptured),
                "formed": int(res.state.books.bridges_formed),
            }
        )
    return out


def stability_cases(cfg) -> dict:
    """Largest stable dt against the guard's dt for stiff and extreme cases."""
    # the JSON's order of the groups (measured in another)
    out = dict.fromkeys(("stiffness", "impacts", "small_rupture_length", "dense_packing"))
    out["stiffness"] = stiffness_limits(cfg)
    out["impacts"] = impact_limits(cfg)
    out["dense_packing"] = dense_limits(cfg)
    out["small_rupture_length"] = small_rupture_length(cfg)
    plot_stability(out)
    return out


def plot_stability(out: dict) -> None:
    """figures/accuracy_stability.png: guard and measured dt of the gases and the impacts."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for law in SPRING_LAWS:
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
    save_figure(fig, "accuracy_stability.png")


def part_stability(cfg, result: dict) -> None:
    result["stability"] = stability_cases(cfg)
