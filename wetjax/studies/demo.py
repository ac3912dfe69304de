"""The built-in default scene (``wetjax demo``): Figs. 2.1-2.2 of the thesis.

A three-layer isostatic pile (16 disks a layer, gap 0.125, R = 0.5) tilted to 80 deg under
g = 1, once dry and once wet (f_LB = 1, S_c = 0.1). The dry pile moves as a whole; the wet pile
holds its layers together and fails at the bridges to the floor, its deepest layer (theory:
g_c = 0.55 for three layers at 80 deg, eq. 2.6). Everything reported is measured here; the
command line draws the snapshots and writes the JSON.
"""

from __future__ import annotations

import math
import os
import platform
import time
from typing import NamedTuple

import numpy as np

from ..model.parameters import Params
from ..model.scene import Scene
from ..sim.runner import initial_state, run
from . import configurations, theory

TILT_DEG = 80.0
GRAVITY = 1.0
RUPTURE_SEPARATION = 0.1
DT = 2e-4
SNAPSHOTS = 4


class DemoCase(NamedTuple):
    scene: Scene
    states: list  # SNAPSHOTS states, evenly spaced from t = 0
    summary: dict


def layer_of(particles) -> np.ndarray:
    """Layer index of every disk (0: the floor), from the rows of the regular pile."""
    y = np.asarray(particles.position)[:, 1]
    levels = np.unique(np.round(y, 6))
    return np.searchsorted(levels, np.round(y, 6))


def bridges_between_layers(state, layer: np.ndarray) -> dict[str, int]:
    """Bridges joining layer l and l + 1, for every l (counted from the state's mask)."""
    idx = np.asarray(state.neighbors.idx)
    i, k = np.nonzero(np.asarray(state.bridges))
    j = idx[i, k]
    out = {}
    for lo in range(int(layer.max())):
        sel = (np.minimum(layer[i], layer[j]) == lo) & (np.maximum(layer[i], layer[j]) == lo + 1)
        out[f"{lo}-{lo + 1}"] = int(sel.sum() // 2)
    return out


def run_demo(quick: bool = True) -> tuple[dict, dict[str, DemoCase]]:
    """Run the dry and the wet pile; (results for the JSON, the two cases with their
    snapshots)."""
    particles, channel = configurations.regular_pile(3)
    layer = layer_of(particles)
    tilt = math.radians(TILT_DEG)
    t_end = 4.0 if quick else 10.0
    steps = int(round(t_end / DT))
    theta_c = theory.critical_angle(0.5, 0.125)
    results = {
        "setting": "quick" if quick else "full",
        "dt": DT,
        "t_end": t_end,
        "tilt_deg": TILT_DEG,
        "gravity": GRAVITY,
        "rupture_separation": RUPTURE_SEPARATION,
        "theory_critical_gravity_3_layers": theory.critical_gravity(3, tilt, theta_c,
                                                                    math.pi * 0.25),
        "cases": {},
    }
    cases = {}
    for wet in (False, True):
        scene = Scene(channel, bridges="minimal" if wet else None, body_forces=("gravity",))
        params = Params(dt=DT, gravity=GRAVITY, tilt=tilt, rupture_separation=RUPTURE_SEPARATION)
        state = initial_state(scene, particles, params)
        every = steps // (SNAPSHOTS - 1)
        t0 = time.perf_counter()
        states = [state]
        for _ in range(SNAPSHOTS - 1):
            state = run(scene, state, params, every).state
            states.append(state)
        wall = time.perf_counter() - t0
        dx = np.asarray(state.position)[:, 0] - np.asarray(particles.position)[:, 0]
        per_layer = {int(k): float(dx[layer == k].mean()) for k in range(1, int(layer.max()) + 1)}
        case = {"mean_displacement_per_layer": per_layer, "wall_seconds": wall,
                "steps": every * (SNAPSHOTS - 1)}
        if wet:
            case["bridges_between_layers_at_end"] = bridges_between_layers(state, layer)
            case["bridges_between_layers_at_start"] = bridges_between_layers(states[0], layer)
            case["ruptures"] = int(state.books.bridges_ruptured)
        name = "wet" if wet else "dry"
        results["cases"][name] = case
        cases[name] = DemoCase(scene, states, case)
    results["machine"] = f"{platform.machine()} {os.cpu_count()} cores, jax CPU"
    results["command"] = "wetjax demo" + ("" if quick else " --full")
    return results, cases
