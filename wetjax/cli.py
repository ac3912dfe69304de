"""Command line: ``wetjax demo`` runs the built-in default scene end to end and writes a figure.

The default scene is the pair of Figs. 2.1-2.2: a three-layer isostatic pile (16 disks a layer,
gap 0.125, R = 0.5) tilted to 80 deg under g = 1, once dry and once wet (f_LB = 1, S_c = 0.1).
The dry pile moves as a whole; the wet pile holds its layers together and fails at the bridges
to the floor, its deepest layer (theory: g_c = 0.55 for three layers at 80 deg, eq. 2.6).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time

import numpy as np


def _layer_of(particles) -> np.ndarray:
    y = np.asarray(particles.position)[:, 1]
    levels = np.unique(np.round(y, 6))
    return np.searchsorted(levels, np.round(y, 6))


def demo(out_dir: str = "figures", quick: bool = True) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import wetjax as wj
    from wetjax import scenes, theory

    particles, channel = scenes.regular_pile(3)
    layer = _layer_of(particles)
    tilt = math.radians(80.0)
    t_end = 4.0 if quick else 10.0
    dt = 2e-4
    steps = int(round(t_end / dt))
    snaps = 4
    theta_c = theory.critical_angle(0.5, 0.125)
    g_c = theory.critical_gravity(3, tilt, theta_c, math.pi * 0.25)
    results = {
        "setting": "quick" if quick else "full",
        "dt": dt,
        "t_end": t_end,
        "tilt_deg": 80.0,
        "gravity": 1.0,
        "rupture_separation": 0.1,
        "theory_critical_gravity_3_layers": g_c,
        "cases": {},
    }
    fig, axes = plt.subplots(2, snaps, figsize=(3.2 * snaps, 5.0))
    for row, wet in enumerate((False, True)):
        scene = wj.Scene(
            channel,
            bridges="minimal" if wet else None,
            body_forces=("gravity",),
            record=("position",) + (("bridges",) if wet else ()),
        )
        params = wj.Params(dt=dt, gravity=1.0, tilt=tilt, rupture_separation=0.1)
        state = wj.initial_state(scene, particles, params)
        every = steps // (snaps - 1)
        t0 = time.perf_counter()
        states = [state]
        for _ in range(snaps - 1):
            state = wj.run(scene, state, params, every).state
            states.append(state)
        wall = time.perf_counter() - t0
        x0 = np.asarray(particles.position)[:, 0]
        dx = np.asarray(state.position)[:, 0] - x0
        per_layer = {int(k): float(dx[layer == k].mean()) for k in range(1, 4)}
        case = {"mean_displacement_per_layer": per_layer, "wall_seconds": wall, "steps": steps}
        if wet:
            idx = np.asarray(state.neighbors.idx)
            i, k = np.nonzero(np.asarray(state.bridges))
            j = idx[i, k]
            between = {}
            for lo in range(3):
                sel = (np.minimum(layer[i], layer[j]) == lo) & (
                    np.maximum(layer[i], layer[j]) == lo + 1
                )
                between[f"{lo}-{lo + 1}"] = int(sel.sum() // 2)
            case["bridges_between_layers_at_end"] = between
            case["bridges_between_layers_at_start"] = {"0-1": 32, "1-2": 32, "2-3": 32}
            case["ruptures"] = int(state.books.bridges_ruptured)
        results["cases"]["wet" if wet else "dry"] = case
        for c, s in enumerate(states):
            wj.render.draw(
                axes[row, c], scene, s, title=f"{'wet' if wet else 'dry'}  t = {float(s.time):.2f}"
            )
    fig.suptitle(
        "Three-layer isostatic pile at 80 deg, g = 1: dry (top) moves as a whole, "
        "wet (bottom) fails at the floor bridges"
    )
    fig.tight_layout()
    os.makedirs(out_dir, exist_ok=True)
    fig.savefig(os.path.join(out_dir, "demo_pile.png"), dpi=110)
    plt.close(fig)
    results["machine"] = f"{platform.machine()} {os.cpu_count()} cores, jax CPU"
    results["command"] = "wetjax demo" + ("" if quick else " --full")
    with open(os.path.join(out_dir, "demo_pile.json"), "w") as f:
        json.dump(results, f, indent=2)
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="wetjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_demo = sub.add_parser("demo", help="run the built-in default scene and write a figure")
    p_demo.add_argument("--out", default="figures", help="output folder (default figures/)")
    p_demo.add_argument("--full", action="store_true", help="longer run (t = 10)")
    args = parser.parse_args(argv)
    if args.command == "demo":
        res = demo(args.out, quick=not args.full)
        dry, wet = res["cases"]["dry"], res["cases"]["wet"]
        print(
            "dry pile, mean downhill displacement per layer:",
            {k: round(v, 3) for k, v in dry["mean_displacement_per_layer"].items()},
        )
        print(
            "wet pile, mean downhill displacement per layer:",
            {k: round(v, 3) for k, v in wet["mean_displacement_per_layer"].items()},
        )
        print(
            "wet pile, bridges between layers at the end (32 each at start):",
            wet["bridges_between_layers_at_end"],
        )
        print(f"wrote {args.out}/demo_pile.png and {args.out}/demo_pile.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
