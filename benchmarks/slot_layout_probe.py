"""What the two remaining slot-layout leads of the second speed round could pay, measured on
wetjax's own dry force kernel before building either into the engine: the N-disk benchmark
system of compare.py (phi = 0.70, nonlinear spring, float64), one core, kernels alternating in
one process (this VM drifts by tens of percent within minutes).

- ``dense``: the engine's force evaluation (``evaluate``) on its Dense slot-major list, K slots
  per disk (1.25x the largest occupancy at allocation).
- ``mean_width``: the same evaluation on the first K' = ceil(mean occupancy) + 1 slots only (the
  pairs beyond are dropped: wrong forces, a timing bound). Any scheme whose width follows the
  mean occupancy instead of the maximum (rows bucketed by occupancy, overflow rows apart) does
  at least this work, so its saving is at most this one.
- ``half_gather``: each pair once, owned by the end with fewer owned plus reaction slots so far
  (the balanced orientation), the reaction read back by a gather through an inverse index built
  with the list (for each disk the flat positions of the slots where it is the partner): the
  force law on K_h slots per disk and a gather of K_r more, no scatter.

Also the whole dry step (``wj.run``), for the share of the step the pair kernel is. Writes
benchmarks/results/slot_layout_probe.json.

    python benchmarks/slot_layout_probe.py [--n 506 5060 50600] [--repeats 30] [--core 0]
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


def half_list(idx, n):
    """(owned partner (K_h, N), owned mask, inverse flat index (K_r, N)) of a Dense list
    ``idx`` (N, K; empty slots hold n): each unordered pair once, owned by the end with fewer
    owned plus reaction slots so far; empty inverse entries point at a zero appended after the
    K_h * N owned slots."""
    import numpy as np

    pairs = {(min(i, j), max(i, j)) for i in range(n) for j in idx[i] if j < n and j != i}
    load = np.zeros(n, int)
    owned = [[] for _ in range(n)]
    for i, j in sorted(pairs):
        own, other = (i, j) if load[i] <= load[j] else (j, i)
        owned[own].append(other)
        load[own] += 1
        load[other] += 1
    kh = max(len(o) for o in owned)
    partner = np.zeros((kh, n), np.uint32)
    mask = np.zeros((kh, n), bool)
    back = [[] for _ in range(n)]
    for i in range(n):
        for k, j in enumerate(owned[i]):
            partner[k, i] = j
            mask[k, i] = True
            back[j].append(k * n + i)
        for k in range(len(owned[i]), kh):
            partner[k, i] = (i + 1) % n  # a real disk: r > 0, masked
    kr = max(len(b) for b in back)
    inverse = np.full((kr, n), kh * n, np.int32)
    for j in range(n):
        inverse[: len(back[j]), j] = back[j]
    return partner, mask, inverse


def measure(n: int, args) -> dict:
    """One system's kernels and step, alternating (see the module docstring)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from averaging_cost import bootstrap_ci

    import wetjax as wj
    from wetjax.sim import neighbors
    from wetjax.sim.evaluate import evaluate, pair_geometry

    params = wj.Params(dt=1e-4, stiffness=1e3)
    particles, box = compare.benchmark_system(n)
    scene = wj.Scene(wj.PeriodicBox(box), repulsion="nonlinear_spring")
    st = wj.initial_state(scene, particles, params)
    st = wj.run(scene, st, params, args.steps, chunk_steps=args.steps).state
    slots = st.slots
    idx = np.asarray(st.neighbors.idx)
    occupancy = (idx < n).sum(1)
    k_mean = int(math.ceil(occupancy.mean())) + 1
    # jax-md's Dense rows hold their neighbours first: the first K' slots are real ones
    assert np.all(np.diff((idx < n).astype(int), axis=1) <= 0)
    trimmed = neighbors.Slots(*(a[:k_mean] for a in slots))
    partner, mask, inverse = (jnp.asarray(a) for a in half_list(idx, n))
    contact, reduced = neighbors.pair_constants(st.radius, partner)
    half_slots = neighbors.Slots(partner, mask, contact, reduced)
    x0, y0 = st.position[:, 0] + 0.0, st.position[:, 1] + 0.0
    tiny = 1e-9  # the positions move a little per evaluation: no loop-invariant hoisting

    def looped(force):
        def run(x0, y0, *data):
            def body(k, acc):
                return force(x0 + tiny * acc[0], y0 + tiny * acc[1], *data)
            return jax.lax.fori_loop(0, args.evaluations, body, (0.0 * x0, 0.0 * y0))
        return jax.jit(run)

    def dense(x, y, sl):
        ev = evaluate(scene, params, jnp.stack([x, y], -1), st.velocity, st.radius, st.mass,
                      st.mobile, sl, None, columns=(x, y))
        return ev.force_columns

    def half(x, y, sl, inverse):
        g = pair_geometry(scene.boundary, (x, y), st.radius, sl)
        f, _ = scene.repulsion.pair(g.r, g.contact, g.reduced_radius, params)
        c = jnp.where(g.active, f, 0.0) / g.r
        zero = jnp.zeros((1,), x.dtype)
        sums = []
        for part in (c * g.dx, c * g.dy):
            back = neighbors.gather(jnp.concatenate([part.ravel(), zero]), inverse)
            sums.append(neighbors.slot_sum(part) - neighbors.slot_sum(back))
        return tuple(sums)

    kernels = {"dense": (looped(dense), (slots,)), "mean_width": (looped(dense), (trimmed,)),
               "half_gather": (looped(half), (half_slots, inverse))}
    # the half list's forces equal the dense list's (one evaluation)
    f_dense = np.asarray(dense(x0, y0, slots)[0])
    f_half = np.asarray(half(x0, y0, half_slots, inverse)[0])
    agree = float(np.max(np.abs(f_half - f_dense)) / np.max(np.abs(f_dense)))
    for fn, data in kernels.values():
        jax.block_until_ready(fn(x0, y0, *data))
    times = {k: [] for k in kernels}
    step_times = []
    for _ in range(args.repeats):
        for name, (fn, data) in kernels.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(x0, y0, *data))
            times[name].append((time.perf_counter() - t0) / (args.evaluations * n) * 1e9)
        t0 = time.perf_counter()
        res = wj.run(scene, st, params, args.steps, chunk_steps=args.steps)
        jax.block_until_ready(res.state.derivatives)
        step_times.append((time.perf_counter() - t0) / (args.steps * n) * 1e9)
    entry = {"N": n, "K": int(idx.shape[1]), "K_mean_width": k_mean,
             "occupancy_mean": float(occupancy.mean()), "occupancy_max": int(occupancy.max()),
             "K_half_owned": int(partner.shape[0]), "K_half_reaction": int(inverse.shape[0]),
             "half_force_relative_error": agree,
             "step_ns_per_disk": float(np.median(step_times))}
    for name, tm in times.items():
        entry[f"{name}_ns_per_disk"] = float(np.median(tm))
    for name in ("mean_width", "half_gather"):
        lo, hi = bootstrap_ci(times["dense"], times[name])
        entry[f"{name}_over_dense"] = {
            "median": float(np.median(times[name]) / np.median(times["dense"])), "ci95": [lo, hi]}
    entry["kernel_share_of_step"] = entry["dense_ns_per_disk"] / entry["step_ns_per_disk"]
    return entry


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[506, 5060, 50600])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--evaluations", type=int, default=200,
                    help="force evaluations per timed call (a fori_loop)")
    ap.add_argument("--steps", type=int, default=400, help="steps per timed run of the step")
    compare.add_one_core_arguments(ap, "slot_layout_probe.json")
    args = ap.parse_args(argv)
    results, out = compare.one_core_start(args, __doc__, "slot_layout_probe.py", argv,
                                          repeats=args.repeats, evaluations=args.evaluations)
    compare.store(results, args, out, (measure(n, args) for n in args.n))
    return 0


if __name__ == "__main__":
    sys.exit(main())
