"""Time per step of the wetjax engine on a periodic box (dry and wet), float64 and float32.

Usage: python benchmarks/step_time.py [--n 506] [--steps 2000] [--out benchmarks/step_time.json]

The configuration is random sequential addition at area fraction 0.5 (the densest RSA reaches;
the 0.70 of chapter 4 needs the compression protocol), non-linear spring A = 1e3, dt = 1e-4,
f_LB = 1, S_c = 0.01. Timings exclude compilation (one warm-up run of the same length first) and
include the host loop's per-chunk checks.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax

import wetjax as wj


def time_scene(n: int, steps: int, wet: bool, dtype: str) -> dict:
    particles, box = wj.scenes.random_box(n, 0.5, seed=1)
    particles = wj.scenes.thermal_velocities(particles, 0.01, seed=2)
    scene = wj.Scene(
        box, repulsion="nonlinear_spring", bridges="minimal" if wet else None, dtype=dtype
    )
    params = wj.Params(dt=1e-4)
    state = wj.initial_state(scene, particles, params)
    t0 = time.perf_counter()
    warm = wj.run(scene, state, params, steps, chunk_steps=steps)
    jax.block_until_ready(warm.state.derivatives)
    # a second warm-up absorbs a possible overflow repair (new capacity, new compile)
    warm = wj.run(scene, warm.state, params, steps, chunk_steps=steps)
    jax.block_until_ready(warm.state.derivatives)
    compile_and_warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = wj.run(scene, warm.state, params, steps, chunk_steps=steps)
    jax.block_until_ready(res.state.derivatives)
    elapsed = time.perf_counter() - t0
    return {
        "n": n,
        "wet": wet,
        "dtype": dtype,
        "steps": steps,
        "us_per_step": elapsed / steps * 1e6,
        "ns_per_disk_step": elapsed / steps / n * 1e9,
        "neighbour_capacity": int(res.state.neighbors.max_occupancy),
        "rebuilds_in_timed_run": int(res.state.books.rebuilds - warm.state.books.rebuilds),
        "compile_and_warmup_s": compile_and_warm,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=506)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "step_time.json"))
    args = ap.parse_args()
    rows = [
        time_scene(args.n, args.steps, wet, dt)
        for wet in (False, True)
        for dt in ("float64", "float32")
    ]
    for r in rows:
        print(
            f"{'wet' if r['wet'] else 'dry'} {r['dtype']} N={r['n']}: "
            f"{r['us_per_step']:.0f} us/step, {r['ns_per_disk_step']:.0f} ns/disk-step "
            f"(K={r['neighbour_capacity']}, compile+warm-up {r['compile_and_warmup_s']:.1f} s)"
        )
    out = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} CPU",
        "command": "python benchmarks/step_time.py",
        "rows": rows,
    }
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
