"""A refactor's cost: the working tree's wetjax against an earlier commit's, both imported into
one process (the base as the package ``wetjax_base``, extracted with ``git archive``; wetjax
imports itself only relatively), chunks alternating on one core, so that the VM's drift between
processes does not enter. A random bidisperse box (phi = 0.45, T = 1, nonlinear spring,
dt = 1e-4; no LAMMPS needed), float64, dry and wet (minimal bridges) through ``run``, and a
short reverse-mode gradient through ``simulate`` (wet, smooth bridges). The two versions must
also agree bit for bit on each final state (checked). Writes benchmarks/results/code_ab.json.

    python benchmarks/code_ab.py --base REV [--n 5060] [--repeats 8] [--steps 384] [--core 0]
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

import compare  # noqa: E402


def import_base(rev: str):
    """The package as it was at ``rev``, importable as ``wetjax_base``."""
    folder = tempfile.mkdtemp(prefix="wetjax-base-")
    archive = subprocess.run(["git", "-C", ROOT, "archive", rev, "wetjax"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)
    os.rename(os.path.join(folder, "wetjax"), os.path.join(folder, "wetjax_base"))
    sys.path.insert(0, folder)
    return importlib.import_module("wetjax_base")


def _forward(wj, n: int, wet: bool, steps: int):
    """(timed function, final-state getter) of ``steps`` steps of the benchmark system."""
    import jax

    params = wj.Params(dt=1e-4, stiffness=1e3, rupture_separation=0.1)
    particles, box = wj.configurations.random_box(n, 0.45, seed=0)
    particles = wj.configurations.thermal_velocities(particles, 1.0, seed=1)
    scene = wj.Scene(box, repulsion="nonlinear_spring", bridges="minimal" if wet else None)
    state = wj.initial_state(scene, particles, params)
    state = wj.run(scene, state, params, steps, chunk_steps=steps).state
    out = {}

    def chunk():
        out["state"] = wj.run(scene, state, params, steps, chunk_steps=steps).state
        jax.block_until_ready(out["state"].derivatives)

    return chunk, lambda: out["state"]


def _gradient(wj, steps: int):
    """(timed function, result getter) of a reverse-mode gradient through ``simulate``: 40
    wet disks, smooth bridges, d(final kinetic energy)/d(stiffness)."""
    import jax

    particles, box = wj.configurations.random_box(40, 0.45, seed=1)
    particles = wj.configurations.thermal_velocities(particles, 0.05, seed=2)
    scene = wj.Scene(box, bridges="minimal_smooth")
    params = wj.Params(dt=1e-3, rupture_width=1e-3)
    state = wj.initial_state(scene, particles, params)
    record = wj.Record(("kinetic_energy",), every=steps)

    def loss(stiffness):
        _, rec = wj.simulate(scene, state, params.replace(stiffness=stiffness), steps, record)
        return rec["kinetic_energy"][-1]

    grad = jax.jit(jax.grad(loss))
    out = {}

    def run():
        out["value"] = jax.block_until_ready(grad(1e3))

    return run, lambda: out["value"]


def measure(packages: dict, case: str, args) -> dict:
    import numpy as np
    from averaging_cost import bootstrap_ci

    fns, results = {}, {}
    for name, wj in packages.items():
        if case == "gradient":
            fns[name], results[name] = _gradient(wj, args.gradient_steps)
        else:
            fns[name], results[name] = _forward(wj, args.n, case == "wet", args.steps)
        fns[name]()  # compile
    times = {name: [] for name in packages}
    for _ in range(args.repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    a, b = (np.asarray(_leaves(results[name]())) for name in packages)
    lo, hi = bootstrap_ci(times["base"], times["tree"])
    return {"case": case, "N": 40 if case == "gradient" else args.n,
            "steps": args.gradient_steps if case == "gradient" else args.steps,
            "base_s": float(np.median(times["base"])), "tree_s": float(np.median(times["tree"])),
            "tree_over_base": {"median": float(np.median(times["tree"])
                                               / np.median(times["base"])), "ci95": [lo, hi]},
            "bit_identical": bool(a.shape == b.shape and np.array_equal(a, b))}


def _leaves(x):
    """A state's derivatives (or a gradient's value) as one host array."""
    import numpy as np

    return np.asarray(getattr(x, "derivatives", x))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", required=True, help="the commit to compare the working tree with")
    ap.add_argument("--n", type=int, default=5060)
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--steps", type=int, default=384)
    ap.add_argument("--gradient-steps", type=int, default=200)
    ap.add_argument("--cases", default="dry,wet,gradient")
    compare.add_one_core_arguments(ap, "code_ab.json")
    args = ap.parse_args(argv)
    rev = subprocess.run(["git", "-C", ROOT, "rev-parse", args.base], check=True,
                         capture_output=True, text=True).stdout.strip()
    results, out = compare.one_core_start(args, __doc__, "code_ab.py", argv, base=rev,
                                          repeats=args.repeats, date=time.strftime("%Y-%m-%d"))
    import wetjax

    base = import_base(rev)
    base.enable_float64()
    packages = {"base": base, "tree": wetjax}
    compare.store(results, args, out,
                  (measure(packages, case, args) for case in args.cases.split(",")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
