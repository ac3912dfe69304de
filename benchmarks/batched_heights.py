"""Does a batch of channel heights pay on one CPU core (issue 43's "the chapter-3 heights as one
vmapped program")? Chapter 3's channel in the chosen model (N-disk Table 2.1 pile of width 18,
the alpha = 0.5 spring with A = 1e4, specular top wall, g = 0.1, 30 deg, S_c = 0.01,
dt = 1e-4) at each height: one after another, each in its own static channel (what
`experiments/chapter3.py --parts flows` runs), against all heights as one batch whose top wall
is the traced `top_wall_shift` under the tallest (bit for bit the static one:
tests/test_channel.py). The mobile disks start as a gas at T_G = 60 (the H = 36 flow's
temperature), so the neighbour list rebuilds as often as in a flow. Chunks alternate in one
process on one core; every timed chunk starts from the same warmed state. Writes
benchmarks/results/batched_heights.json.

    python benchmarks/batched_heights.py [--heights 18 24 30 36] [--repeats 8] [--steps 5000]
        [--core 0]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import compare  # noqa: E402


def measure(args) -> dict:
    import jax
    import numpy as np
    from averaging_cost import bootstrap_ci

    import wetjax as wj
    from wetjax.studies import channel as ch

    pile, open_channel = wj.protocols.sedimented_pile(args.n, width=18.0, seed=0)
    gas = wj.configurations.thermal_velocities(pile, 60.0, seed=1)
    heights = sorted(args.heights)
    params = wj.Params(dt=1e-4, stiffness=1e4, tilt=math.radians(30.0), gravity=0.1,
                       rupture_separation=0.01)

    def channel(height):
        return ch.scene(wj.Channel(open_channel.width, top_wall=height, bottom_wall=True,
                                   wall="specular"), repulsion="nonlinear_spring")

    scenes = {h: channel(h) for h in heights}
    cases = {f"H={h:g}": (scenes[h], params, wj.initial_state(scenes[h], gas, params))
             for h in heights}
    tallest = scenes[heights[-1]]
    shifted = params.replace(top_wall_shift=np.array([h - heights[-1] for h in heights]))
    batch = ("batch", tallest, shifted, wj.initial_states(tallest, gas, shifted))
    compile_s = {}

    def warm(name, scene, p, state):
        t0 = time.perf_counter()
        state = wj.run(scene, state, p, args.steps, chunk_steps=args.steps).state
        compile_s[name] = time.perf_counter() - t0  # the compile and one chunk
        return wj.run(scene, state, p, args.steps, chunk_steps=args.steps).state

    warmed = {name: (scene, p, warm(name, scene, p, s)) for name, (scene, p, s) in cases.items()}
    warmed["batch"] = batch[1], batch[2], warm(*batch)
    grown = {}

    def chunk(name) -> float:
        scene, p, state = warmed[name]
        t0 = time.perf_counter()
        out = wj.run(scene, state, p, args.steps, chunk_steps=args.steps).state
        jax.block_until_ready(out.derivatives)
        seconds = time.perf_counter() - t0
        grown[name] = grown.get(name, False) or (out.neighbors.idx.shape
                                                 != state.neighbors.idx.shape)
        return seconds

    sequential, batched = [], []
    for _ in range(args.repeats):
        sequential.append(sum(chunk(name) for name in cases))
        batched.append(chunk("batch"))
    per_step = 1e6 / (args.steps * len(heights))  # us per height-step
    lo, hi = bootstrap_ci(sequential, batched)
    return {"N": args.n, "heights": heights, "steps_per_chunk": args.steps,
            "us_per_height_step": {"sequential": float(np.median(sequential)) * per_step,
                                   "batch": float(np.median(batched)) * per_step},
            "batch_over_sequential": {"median": float(np.median(batched)
                                                      / np.median(sequential)),
                                      "ci95": [lo, hi]},
            "compile_and_first_chunk_s": compile_s,
            "list_grew_in_a_timed_chunk": grown,
            "slots": {name: int(w[2].neighbors.idx.shape[-1]) for name, w in warmed.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--heights", type=float, nargs="+", default=[18.0, 24.0, 30.0, 36.0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--steps", type=int, default=5000)
    compare.add_one_core_arguments(ap, "batched_heights.json")
    args = ap.parse_args(argv)
    results, out = compare.one_core_start(args, __doc__, "batched_heights.py", argv,
                                          repeats=args.repeats, steps=args.steps,
                                          date=time.strftime("%Y-%m-%d"))
    compare.store(results, args, out, [measure(args)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
