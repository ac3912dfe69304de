"""The GPU measurement, one command, for the day a GPU is lent (about 15 minutes of device time,
all tries together): single systems of the LAMMPS peer's disks at N = 506 .. 202400 (dry and wet;
float64, mixed, float32), vmapped ensembles of the N = 506 system (32 .. 4096 replicas, aggregate
disk-steps per second), the reverse-mode gradient's cost against the forward run, compile times
and peak device memory. Writes one JSON (device, JAX version, every row; rows the time budget
left out are listed as skipped).

    python benchmarks/gpu.py                    # on the GPU machine (budget 420 s of timing)
    python benchmarks/gpu.py --cpu --tiny       # the same code paths here, in seconds (tested)

The GPU machine has JAX with CUDA but no network. What travels (`run`'s carry): the working
tree (the project, installed there with `pip install --no-deps -e .`), jax-md as a wheel in
`benchmarks/.wheels/` (`pip download --no-deps jax-md==0.2.29 -d benchmarks/.wheels`), and the
peer's packings `benchmarks/.lammps/data.disks.N*` (made here by benchmarks/compare.py). The
first lines check that jax, jax-md, wetjax and a device import and run, so a broken set-up
costs seconds. Prepared call (docs/performance.md):

    pip install --no-deps benchmarks/.wheels/jax_md-*.whl && pip install --no-deps -e . \
      && python benchmarks/gpu.py --out $OUT/gpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

FULL = dict(sizes=(506, 5060, 50600, 202400), dtypes=("float64", "mixed", "float32"),
            replicas=(32, 256, 1024, 4096), steps=1000, chunks=3, gradient_steps=2000)
# --tiny covers each code path once (each scene, each precision, each kind of row), not
# their cross product: five compiles instead of seven, with "mixed" covered too
TINY = dict(sizes=(48,), dtypes=("float64", "float32", "mixed"), replicas=(2,), steps=50,
            chunks=2, gradient_steps=100, cover=True)


def check_setup(cpu: bool) -> dict:
    """Import everything and run one tiny program on the device: seconds, before any row."""
    import jax
    import jax.numpy as jnp
    import jax_md  # noqa: F401

    import wetjax as wj

    wj.enable_float64()
    devices = jax.devices()
    if not cpu and devices[0].platform != "gpu":
        raise SystemExit(f"gpu.py: no GPU (devices: {devices}); use --cpu to run on the CPU")
    jax.block_until_ready(jnp.ones(8) * 2.0)
    return dict(device=str(devices[0].device_kind), platform=devices[0].platform,
                devices=len(devices), jax=jax.__version__, python=platform.python_version())


def system(n: int, tiny: bool):
    """(particles, box length): the peer's packing (compare.benchmark_system), or for --tiny a
    random gas that needs no LAMMPS."""
    import numpy as np

    import wetjax as wj

    if not tiny:
        from compare import benchmark_system

        return benchmark_system(n)
    particles, box = wj.configurations.random_box(n, 0.5, seed=1)
    particles = wj.configurations.thermal_velocities(particles, 1.0, seed=2)
    return particles._replace(species=np.asarray(particles.species, np.int32)), box.width


def peak_bytes() -> int | None:
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def single(n: int, wet: bool, dtype: str, replicas: int, cfg: dict, tiny: bool) -> dict:
    """Compile, then time ``chunks`` chunks of ``steps`` steps (median)."""
    import jax

    import wetjax as wj

    particles, box = system(n, tiny)
    scene = wj.Scene(wj.PeriodicBox(box), repulsion="nonlinear_spring",
                     bridges="minimal" if wet else None, dtype=dtype)
    params = wj.Params(dt=1e-4, stiffness=1e3, rupture_separation=0.1)
    state = (wj.initial_state(scene, particles, params) if replicas == 1 else
             wj.initial_states(scene, particles, params, batch_size=replicas))
    steps = cfg["steps"]
    t0 = time.perf_counter()
    state = wj.run(scene, state, params, steps, chunk_steps=steps).state
    jax.block_until_ready(state.derivatives)
    first = time.perf_counter() - t0
    times = []
    for _ in range(cfg["chunks"]):
        t0 = time.perf_counter()
        state = wj.run(scene, state, params, steps, chunk_steps=steps).state
        jax.block_until_ready(state.derivatives)
        times.append(time.perf_counter() - t0)
    median = sorted(times)[len(times) // 2]
    return dict(kind="ensemble" if replicas > 1 else "single", n=n,
                scene="wet" if wet else "dry", dtype=dtype, replicas=replicas, steps=steps,
                seconds=times, disk_steps_per_s=steps * n * replicas / median,
                compile_s=max(first - median, 0.0), peak_bytes=peak_bytes())


def gradient(cfg: dict, tiny: bool) -> dict:
    """value_and_grad of the final kinetic energy of a wet run with respect to (S_c, f_LB, b)
    against the same forward function, both jitted (compile and run timed apart)."""
    import jax
    import jax.numpy as jnp

    import wetjax as wj

    n = cfg["sizes"][0]
    particles, box = system(n, tiny)
    scene = wj.Scene(wj.PeriodicBox(box), bridges="minimal", drag=True)
    record = wj.Record(("kinetic_energy",), every=max(cfg["gradient_steps"] // 20, 1))
    base = wj.Params(dt=1e-4, rupture_separation=0.1, drag=0.5)
    state = wj.initial_state(scene, particles, base, extra_capacity=4)
    steps = cfg["gradient_steps"]

    def final_energy(x):
        p = base.replace(rupture_separation=x[0], capillary_force=x[1], drag=x[2])
        return wj.simulate(scene, state, p, steps, record)[1]["kinetic_energy"][-1]

    x0 = jnp.asarray([0.1, 1.0, 0.5])
    out = {}
    for mode, fn in (("forward", final_energy), ("gradient", jax.value_and_grad(final_energy))):
        t0 = time.perf_counter()
        compiled = jax.jit(fn).lower(x0).compile()
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(x0))
        out[mode] = dict(seconds=time.perf_counter() - t0, compile_s=compile_s)
    return dict(kind="gradient", n=n, steps=steps, **out, peak_bytes=peak_bytes(),
                time_ratio=out["gradient"]["seconds"] / out["forward"]["seconds"])


def plan(cfg: dict) -> list[tuple]:
    """Every row in the order run: the cheap ones first, so a short lease still fills most."""
    if cfg.get("cover"):  # dry float64, wet float32, dry mixed; a wet ensemble; the gradient
        n = cfg["sizes"][0]
        rows = [("single", n, k % 2 == 1, dtype, 1) for k, dtype in enumerate(cfg["dtypes"])]
        return rows + [("ensemble", n, True, "float64", r) for r in cfg["replicas"]] + [
            ("gradient",)]
    rows = [("single", n, wet, dtype, 1) for n in cfg["sizes"] for wet in (False, True)
            for dtype in cfg["dtypes"]]
    rows += [("ensemble", cfg["sizes"][0], wet, "float64", r) for r in cfg["replicas"]
             for wet in (False, True)]
    return rows + [("gradient",)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cpu", action="store_true", help="run on the CPU (no GPU needed)")
    ap.add_argument("--tiny", action="store_true", help="tiny systems: the code paths in seconds")
    ap.add_argument("--budget", type=float, default=420.0,
                    help="seconds of measurement after which the remaining rows are skipped")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "gpu.json"))
    args = ap.parse_args(argv)
    if args.cpu:
        os.environ["JAX_PLATFORMS"] = "cpu"
    t_start = time.perf_counter()
    setup = check_setup(args.cpu)
    print(f"set-up fine: {setup} ({time.perf_counter() - t_start:.1f} s)", flush=True)
    cfg = TINY if args.tiny else FULL
    rows, skipped = [], []
    for row in plan(cfg):
        if time.perf_counter() - t_start > args.budget:
            skipped.append(list(row))
            continue
        try:
            out = gradient(cfg, args.tiny) if row[0] == "gradient" else single(
                row[1], row[2], row[3], row[4], cfg, args.tiny)
        except Exception as err:  # noqa: BLE001 -- a row that fails (memory) is a result too
            out = dict(kind=row[0], row=list(row), error=f"{type(err).__name__}: {err}"[:300])
        rows.append(out)
        print(json.dumps({k: v for k, v in out.items() if k != "seconds"}), flush=True)
    result = dict(setup, setting="tiny" if args.tiny else "full", command="python "
                  "benchmarks/gpu.py" + (" --cpu" if args.cpu else "")
                  + (" --tiny" if args.tiny else ""), budget_s=args.budget,
                  wall_s=time.perf_counter() - t_start, date=time.strftime("%Y-%m-%d %H:%M"),
                  machine=platform.node(), rows=rows, skipped=skipped)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"wrote {args.out} ({len(rows)} rows, {len(skipped)} skipped, "
          f"{result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
