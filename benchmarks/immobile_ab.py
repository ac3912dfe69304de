"""What immobile disks cost (issue 21's lead "immobile disks need no integration and no pairs
among themselves"): a sedimented wet pile of chapter 2 (Table 2.1, N disks in a channel of
width 18, its floor immobilized) timed with its floor and without it (the floor's disks
removed, gravity 0 so that both stay at rest), chunks alternating in one process on one core.
Removing the floor drops its integration, its pairs among themselves and its pairs with the
mobile disks: the time saved bounds from above what skipping the first two could save.
Writes benchmarks/results/immobile_ab.json.

    python benchmarks/immobile_ab.py [--n 200 300] [--repeats 8] [--steps 4000] [--core 0]
"""

from __future__ import annotations

import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import compare  # noqa: E402


def measure(n: int, args) -> dict:
    import jax
    import numpy as np
    from averaging_cost import bootstrap_ci

    import wetjax as wj

    pile, channel = wj.protocols.sedimented_pile(n, seed=0)
    mobile = np.asarray(pile.mobile, bool)
    without = wj.Particles(*(None if x is None else np.asarray(x)[mobile] for x in pile))
    scene = wj.Scene(channel, bridges="minimal", body_forces="gravity")
    params = wj.Params(dt=5e-4, gravity=0.0, rupture_separation=0.01)
    states = {}
    for name, particles in (("with_floor", pile), ("without_floor", without)):
        state = wj.initial_state(scene, particles, params)
        for _ in range(2):  # compile; absorb the first overflow repair
            state = wj.run(scene, state, params, args.steps, chunk_steps=args.steps).state
        states[name] = state

    def chunk(name: str) -> float:
        t0 = time.perf_counter()
        jax.block_until_ready(wj.run(scene, states[name], params, args.steps,
                                     chunk_steps=args.steps).state.derivatives)
        return (time.perf_counter() - t0) / args.steps * 1e6

    times = {"with_floor": [], "without_floor": []}
    for _ in range(args.repeats):
        for name in times:
            times[name].append(chunk(name))
    lo, hi = bootstrap_ci(times["with_floor"], times["without_floor"])
    return {"N": n, "floor_disks": int((~mobile).sum()),
            "us_per_step": {k: float(np.median(v)) for k, v in times.items()},
            "without_over_with": {"median": float(np.median(times["without_floor"])
                                                  / np.median(times["with_floor"])),
                                  "ci95": [lo, hi]}}


def main(argv=None) -> int:
    return compare.one_core_main(argv, __doc__, "immobile_ab.py", "immobile_ab.json", [200, 300],
                                 4000, lambda n, args: [measure(n, args)])


if __name__ == "__main__":
    sys.exit(main())
