"""The accuracy study's shared ground: the quick and full settings, the force laws, the gases
and the two-disk impact, the guard's dt, and the work-precision cases with their float64
Gear-5 references."""

from __future__ import annotations

import os

import matplotlib.pyplot as plt
import numpy as np
import reporting

import wetjax as wj

wj.enable_float64()
from wetjax import configurations as scenes  # noqa: E402
from wetjax import stability  # noqa: E402
from wetjax.studies import accuracy  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
FIG = os.path.join(ROOT, "figures")
LAWS = {
    "schulz": "Schulz",
    "lennard_jones": "LJ",
    "nonlinear_spring": "non-linear spring",
    "hertz": "Hertz",
}
FRACTIONS = (1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)
TARGETS = (1e-4, 1e-6)  # the relative energy errors the time-step tables answer for

SETTINGS = {
    "full": {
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
    },
    "quick": {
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
    },
}


def gas(n: int, bidisperse: bool, seed: int = 0, temperature: float = 0.1):
    particles, box = scenes.random_box(n, 0.3, bidisperse=bidisperse, seed=seed)
    return scenes.thermal_velocities(particles, temperature, seed=seed + 1), box


def guard_dt(scene, particles, params) -> float:
    return stability.max_stable_time_step(scene, particles, params)


def rms_distance(box, a, b) -> float:
    d = np.asarray(box.displacement(a, b))
    return float(np.sqrt(np.mean(np.sum(d * d, -1))))


def two_disk_impact(speed: float):
    return wj.make_particles(
        [[3.0, 4.0], [4.2, 4.0]], 0.5, velocity=[[speed / 2, 0.0], [-speed / 2, 0.0]]
    )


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


def save_figure(fig, name: str) -> None:
    """figures/<name> at 120 dpi, through the command's result files; the figure is closed."""
    fig.tight_layout()
    reporting.RESULTS.save_figure(fig, os.path.join(FIG, name), dpi=120)
    plt.close(fig)
