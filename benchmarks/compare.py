"""Side-by-side speed: wetjax (dry, wet, float64/32/mixed, one system and a 32-replica ensemble
on all cores), jax-md used the plain way, and LAMMPS, on the same 2D soft-disk system.

    python benchmarks/compare.py                 # N = 506, all peers, writes compare.json + README
    python benchmarks/compare.py --sizes 506,5060,50600,202400 --only wetjax_dry   # cost growth
    python benchmarks/compare.py --case wetjax --n 506 ...   # one case (used internally)

System (the LAMMPS peer in ../shared/peers/lammps): N bidisperse disks (radii 1/2.4, 1.4/2.4,
mass = area), area fraction 0.70, periodic square box, F = A RiRj/(Ri+Rj) delta**0.5 with A = 1e3,
NVE (no drag, no damping), dt = 1e-4, Gaussian velocities at T = 1. The configuration is the
peer's own ``in.prep`` packing (data.disks.N*), read by every code, so all run the same disks.
Every case runs in its own process (peak memory = that process's max RSS); times exclude
compilation (reported separately) and are the median of several timed chunks.
LAMMPS is optional (``pip install "lammps[mpi]"``, the ``bench`` extra); without ``lmp`` next
to this Python its rows are skipped with a message.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import time
from collections.abc import Iterable

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PEER = os.path.join(os.path.dirname(ROOT), "shared", "peers", "lammps")
WORK = os.path.join(HERE, ".lammps")  # writable copy of the peer (git-ignored)
BIN = os.path.dirname(sys.executable)


def lammps_bin(name: str) -> str | None:
    path = os.path.join(BIN, name)
    return path if os.path.exists(path) else shutil.which(name)


def prepare_data(n: int) -> str:
    """The peer's packing of n disks at phi = 0.70 (made with its in.prep if missing)."""
    if not os.path.isdir(WORK):
        if not os.path.isdir(PEER):
            raise SystemExit(f"the LAMMPS peer folder {PEER} is missing")
        shutil.copytree(PEER, WORK)
    data = os.path.join(WORK, f"data.disks.N{n}")
    if not os.path.exists(data):
        lmp = lammps_bin("lmp")
        if lmp is None:
            raise SystemExit("no LAMMPS (lmp) to prepare the packing: pip install 'lammps[mpi]'")
        if not os.path.exists(os.path.join(WORK, "table.disks")):
            subprocess.run([sys.executable, "make_table.py", "-o", "table.disks"], cwd=WORK,
                           check=True, capture_output=True)
        subprocess.run([lmp, "-in", "in.prep", "-log", "none", "-screen", "none", "-var", "N",
                        str(n)], cwd=WORK, check=True, capture_output=True)
    return data


def read_data(path: str):
    """(positions (N, 2), radii (N,), species (N,), box length) from a LAMMPS data file."""
    import numpy as np

    with open(path) as f:
        lines = f.read().splitlines()
    box = next(float(line.split()[1]) for line in lines if line.endswith("xlo xhi"))
    start = next(k for k, line in enumerate(lines) if line.startswith("Atoms")) + 2
    rows = []
    for line in lines[start:]:
        if not line.strip():
            break
        rows.append(line.split())
    rows.sort(key=lambda r: int(r[0]))
    kind = np.array([int(r[1]) for r in rows])
    radius = np.array([0.5 * float(r[2]) for r in rows])
    pos = np.array([[float(r[4]), float(r[5])] for r in rows]) % box
    return pos, radius, kind - 1, box


def add_one_core_arguments(ap, default_out: str) -> None:
    """The --core, --out and --force options of the one-core A/B scripts."""
    ap.add_argument("--core", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(HERE, "results", default_out))
    ap.add_argument("--force", action="store_true",
                    help="replace the JSON an earlier run wrote (else the run refuses)")


def one_core_start(args, doc: str, script: str, argv, **fields):
    """(result files, output dict) of a one-core A/B script: refuses to replace an earlier JSON
    without --force (checked before the measurement), float64, the process on ``args.core``."""
    from wetjax.io.results import ResultFiles

    results = ResultFiles(args.force)
    results.check(args.out)
    import wetjax as wj

    wj.enable_float64()
    wj.cores.use_cores([args.core])
    out = {"what": doc.split("\n\n")[0], "machine": platform.processor() or platform.machine(),
           "core": args.core, **fields,
           "command": f"python benchmarks/{script} " + " ".join(argv or sys.argv[1:]),
           "systems": []}
    return results, out


def store(results, args: argparse.Namespace, out: dict, entries: Iterable[dict]) -> str:
    """Append each entry (an iterable: measured as it is drawn) to ``out["systems"]``, printed
    as it comes, then write ``out`` to ``args.out``; the path written."""
    for entry in entries:
        out["systems"].append(entry)
        print(entry, flush=True)
    path = results.write_json(args.out, out)
    print("wrote", path)
    return path


def one_core_main(argv, doc: str, script: str, default_out: str, default_n: list[int],
                  default_steps: int, measure) -> int:
    """The main of a one-core A/B script: --n, --repeats (8), --steps, --core, --out, --force;
    ``measure(n, args)`` returns the list of entries for one N, each printed and stored."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=default_n)
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--steps", type=int, default=default_steps)
    add_one_core_arguments(ap, default_out)
    args = ap.parse_args(argv)
    results, out = one_core_start(args, doc, script, argv, repeats=args.repeats,
                                  steps=args.steps, date=time.strftime("%Y-%m-%d"))
    store(results, args, out, (e for n in args.n for e in measure(n, args)))
    return 0


def benchmark_system(n: int):
    """(particles, box length) of the benchmark system every script here times: the peer's
    packing of n disks (``prepare_data``), all mobile, Gaussian velocities at temperature 1
    (seed 0)."""
    import numpy as np

    import wetjax as wj

    pos, radius, species, box = read_data(prepare_data(n))
    particles = wj.Particles(pos, radius, species.astype(np.int32), np.ones(len(radius), bool),
                             gaussian_velocities(radius, 1.0, seed=0))
    return particles, box


def gaussian_velocities(radius, temperature: float, seed: int):
    import numpy as np

    rng = np.random.default_rng(seed)
    mass = np.pi * radius**2
    v = rng.normal(size=(radius.size, 2)) * np.sqrt(temperature / mass)[:, None]
    v -= (mass[:, None] * v).sum(0) / mass.sum()
    return v


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed_chunks(advance, chunks: int):
    """Run ``advance()`` (one chunk, blocking) ``chunks`` times; (median seconds, all)."""
    times = []
    for _ in range(chunks):
        t0 = time.perf_counter()
        advance()
        times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2], times


def case_wetjax(n: int, wet: bool, dtype: str, steps: int, chunks: int, replicas: int,
                skin: float | None, cores: str | None = None, sequential: bool = False,
                averaged: bool = False, dense_slots: bool = False) -> dict:
    import jax
    import numpy as np

    import wetjax as wj

    wj.enable_float64()  # as the benchmarks always ran (float32 scenes run in float32 anyway)
    import wetjax.sim.runner  # noqa: F401  -- load the engine (jax-md) before any timing

    # dense_slots: the fast path without its two-level slots (the A/B of the layout)
    slots = "dense" if dense_slots else "auto"

    if cores:
        wj.cores.use_cores(int(c) for c in cores.split(","))

    particles, box = benchmark_system(n)
    scene = wj.Scene(wj.PeriodicBox(box), repulsion="nonlinear_spring",
                     bridges="minimal" if wet else None, dtype=dtype)
    params = wj.Params(dt=1e-4, stiffness=1e3, rupture_separation=0.1)
    kw = {} if skin is None else {"skin": skin}
    t0 = time.perf_counter()
    if sequential:  # independent replicas one after another (what each run_replicas worker does)
        states = [wj.initial_state(scene, particles, params, **kw) for _ in range(replicas)]
    elif replicas > 1:
        states = [wj.initial_states(scene, particles, params, batch_size=replicas, **kw)]
        if len(jax.devices()) > 1:
            states = [wj.sharding.shard_batch(states[0])]
    else:
        states = [wj.initial_state(scene, particles, params, **kw)]
    holder = {"states": states}
    average = None
    if averaged:
        # issue 17's measured case: velocity, area-fraction, temperature and stress profiles
        # along x and a bridge-number histogram, sampled every 10 steps; one window per chunk
        average = wj.Average(("profile_velocity", "profile_area_fraction",
                              "profile_temperature", "profile_stress"), sample_every=10,
                             window=steps, blocks=2, bins=wj.Bins(axis=0),
                             histograms=(wj.Histogram("bridges_per_disk"),) if wet else ())

    def advance():
        out = []
        for state in holder["states"]:
            res = wj.run(scene, state, params, steps, chunk_steps=steps, average=average,
                         slots=slots)
            jax.block_until_ready(res.state.derivatives)
            out.append(res.state)
        holder["states"] = out

    advance()  # compile + first chunk
    first = time.perf_counter() - t0
    advance()  # absorbs an overflow repair (new capacity: one more compile)
    median, times = timed_chunks(advance, chunks)
    disks = n * replicas
    state = holder["states"][0]
    rebuilds = int(np.max(np.asarray(state.books.rebuilds)))
    return {"code": "wetjax", "scene": ("wet" if wet else "dry"), "dtype": dtype, "n": n,
            "replicas": replicas, "devices": len(jax.devices()), "steps_per_chunk": steps,
            "cores": cores or "all", "sequential_replicas": sequential, "averaged": averaged,
            "ns_per_disk_step": median / steps / disks * 1e9,
            "disk_steps_per_s": steps * disks / median,
            "compile_s": max(first - median, 0.0), "peak_mib": peak_mib(),
            "neighbour_capacity": int(state.neighbors.max_occupancy),
            "rebuilds_per_1000_steps": 1000.0 * rebuilds / float(np.max(np.asarray(state.step))),
            "chunk_seconds": times}


def case_jaxmd(n: int, dtype: str, steps: int, chunks: int) -> dict:
    import jax

    if dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from jax_md import energy, partition, simulate, space

    pos, radius, species, box = read_data(prepare_data(n))
    ftype = jnp.float64 if dtype == "float64" else jnp.float32
    r = np.array([1 / 2.4, 1.4 / 2.4])
    sigma = r[:, None] + r[None, :]
    eps_force = 1e3 * r[:, None] * r[None, :] / sigma  # F = eps_force delta**0.5
    # jax-md soft sphere: E = eps/alpha (1 - d/sigma)**alpha, F = eps/sigma (delta/sigma)**0.5
    epsilon = eps_force * sigma**1.5
    displacement, shift = space.periodic(box)
    neighbor_fn, energy_fn = energy.soft_sphere_neighbor_list(
        displacement, box, species=jnp.asarray(species), sigma=jnp.asarray(sigma, ftype),
        epsilon=jnp.asarray(epsilon, ftype), alpha=1.5, dr_threshold=0.3,
        format=partition.Dense)
    init, apply = simulate.nve(energy_fn, shift, 1e-4)
    R = jnp.asarray(pos, ftype)
    nbrs = neighbor_fn.allocate(R)
    mass = jnp.asarray(np.pi * radius**2, ftype)
    state = init(jax.random.PRNGKey(0), R, kT=1.0, mass=mass, neighbor=nbrs)

    @jax.jit
    def chunk(state, nbrs):
        def body(_, carry):
            s, nb = carry
            nb = nb.update(s.position)
            return apply(s, neighbor=nb), nb
        return jax.lax.fori_loop(0, steps, body, (state, nbrs))

    holder = {"s": (state, nbrs)}

    def advance():
        out = chunk(*holder["s"])
        jax.block_until_ready(out[0].position)
        if out[1].did_buffer_overflow:
            holder["s"] = (holder["s"][0], neighbor_fn.allocate(holder["s"][0].position))
            return advance()
        holder["s"] = out

    t0 = time.perf_counter()
    advance()
    first = time.perf_counter() - t0
    median, times = timed_chunks(advance, chunks)
    return {"code": "jax-md", "scene": "dry", "dtype": dtype, "n": n, "replicas": 1,
            "devices": 1, "steps_per_chunk": steps,
            "ns_per_disk_step": median / steps / n * 1e9, "disk_steps_per_s": steps * n / median,
            "compile_s": max(first - median, 0.0), "peak_mib": peak_mib(),
            "chunk_seconds": times}


LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")


def case_lammps(n: int, steps: int, processes: int, core: int | None = None) -> dict | None:
    """LAMMPS's timed run of the benchmark system; its "Loop time" (no set-up). With ``core``
    (one process only) the process is confined to that core by taskset."""
    lmp = lammps_bin("lmp")
    if lmp is None:
        return None
    prepare_data(n)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    confine = [] if core is None else ["taskset", "-c", str(core)]
    procs = []
    t0 = time.perf_counter()
    for k in range(processes):
        log = os.path.join(WORK, f"bench.N{n}.p{k}.log")
        procs.append((subprocess.Popen(
            [*confine, lmp, "-in", "in.bench", "-log", log, "-screen", "none", "-var", "N", str(n),
             "-var", "pstyle", "table", "-var", "steps", str(steps)],
            cwd=WORK, env=env), log))
    loops = []
    for p, log in procs:
        if p.wait() != 0:
            raise SystemExit(f"LAMMPS failed, see {log}")
        m = LOOP.search(open(log).read())
        loops.append(float(m.group(1)))
    wall = time.perf_counter() - t0
    slowest = max(loops)
    return {"code": "LAMMPS", "scene": "dry", "dtype": "float64", "n": n,
            "replicas": processes, "devices": processes, "steps_per_chunk": steps,
            # aggregate over the processes, like the ensemble rows
            "ns_per_disk_step": slowest / steps / n / processes * 1e9,
            "disk_steps_per_s": processes * steps * n / slowest,
            "compile_s": 0.0, "peak_mib": None, "wall_s": wall, "loop_seconds": loops}


def _cores_env(args_list: list[str]) -> dict:
    """WETJAX_CORES for a case confined with --cores: set before the case's jax starts, so XLA
    sizes its thread pool for one core (confining it afterwards keeps two threads on one core,
    measured slower)."""
    if "--cores" in args_list:
        return {"WETJAX_CORES": args_list[args_list.index("--cores") + 1]}
    return {}


def run_case(args_list: list[str], env_extra: dict | None = None) -> dict | None:
    env = dict(os.environ, **(env_extra or {}), **_cores_env(args_list))
    out = subprocess.run([sys.executable, __file__, "--case", *args_list], capture_output=True,
                         text=True, env=env)
    if out.returncode != 0:
        sys.stderr.write(out.stderr[-4000:])
        raise SystemExit(f"case {args_list} failed")
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_processes(args_list: list[str], processes: int) -> dict:
    """``processes`` concurrent wetjax cases, process k confined to core k, each running its
    share of the replicas one after the other; the row is their aggregate throughput."""
    procs = [subprocess.Popen([sys.executable, __file__, "--case", "wetjax", *args_list,
                               "--cores", str(k), "--sequential", "1"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True,
                              env=dict(os.environ, WETJAX_CORES=str(k)))
             for k in range(processes)]
    rows = []
    for p in procs:
        out, err = p.communicate()
        if p.returncode != 0:
            sys.stderr.write(err[-4000:])
            raise SystemExit(f"case {args_list} failed")
        rows.append(json.loads(out.strip().splitlines()[-1]))
    total = sum(r["disk_steps_per_s"] for r in rows)
    row = dict(rows[0])
    row.update(replicas=sum(r["replicas"] for r in rows), devices=processes,
               cores=",".join(r["cores"] for r in rows), disk_steps_per_s=total,
               ns_per_disk_step=1e9 / total, compile_s=max(r["compile_s"] for r in rows),
               per_process_ns_per_disk_step=[r["ns_per_disk_step"] for r in rows])
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=("wetjax", "jaxmd", "lammps"))
    ap.add_argument("--n", type=int, default=506)
    ap.add_argument("--wet", type=int, default=0)
    ap.add_argument("--dtype", default="float64")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--chunks", type=int, default=5)
    ap.add_argument("--replicas", type=int, default=1)
    ap.add_argument("--processes", type=int, default=1)
    ap.add_argument("--skin", type=float)
    ap.add_argument("--cores", help="confine the case to these cores (comma-separated)")
    ap.add_argument("--averaged", type=int, default=0,
                    help="1: also average profiles and a histogram in the loop (issue 17)")
    ap.add_argument("--dense-slots", type=int, default=0,
                    help="1: keep the dense (K, N) slots (no two-level slots in the fast path)")
    ap.add_argument("--sequential", type=int, default=0,
                    help="run the replicas one after another instead of vmapped")
    ap.add_argument("--sizes", default="506")
    ap.add_argument("--only", default="", help="comma-separated row names to run")
    ap.add_argument("--out", help="JSON file (default: compare.json for N = 506 alone, "
                    "cost_growth.json for --sizes)")
    ap.add_argument("--force", action="store_true",
                    help="replace the JSON an earlier run wrote (else the run refuses)")
    ap.add_argument("--readme-only", action="store_true",
                    help="only rewrite the performance page's blocks (compare, cost-growth) "
                         "from the stored JSON files")
    args = ap.parse_args(argv)
    if args.readme_only:
        for name, write in (("compare.json", write_readme), ("cost_growth.json",
                                                             write_cost_growth)):
            with open(os.path.join(HERE, "results", name)) as f:
                write(json.load(f))
        return 0
    if args.case == "wetjax":
        print(json.dumps(case_wetjax(args.n, bool(args.wet), args.dtype, args.steps,
                                     args.chunks, args.replicas, args.skin, args.cores,
                                     bool(args.sequential), bool(args.averaged),
                                     bool(args.dense_slots))))
        return 0
    if args.case == "jaxmd":
        print(json.dumps(case_jaxmd(args.n, args.dtype, args.steps, args.chunks)))
        return 0
    if args.case == "lammps":
        print(json.dumps(case_lammps(args.n, args.steps, args.processes)))
        return 0

    from wetjax.io.results import ResultFiles

    results = ResultFiles(args.force)
    if args.out is None:
        args.out = os.path.join(HERE, "results", "compare.json" if args.sizes == "506" else
                                "cost_growth.json")
    results.check(args.out)  # before the measurement, not after it
    rows = []
    have_lammps = lammps_bin("lmp") is not None
    if not have_lammps:
        print("LAMMPS rows skipped: no `lmp` next to this Python (pip install 'lammps[mpi]')")
    only = set(filter(None, args.only.split(",")))
    two = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    for n in (int(s) for s in args.sizes.split(",")):
        steps = max(200, min(args.steps, int(2e6 / n)))
        one = ["--cores", "0"]  # a single system runs on one core (see wetjax.cores)
        plan = [
            # the peer first, on a rested machine: after minutes of load this VM runs slower
            # (LAMMPS on one process: 19.7-28.4 ns alone, 31.2-32.5 at the end of a table run)
            ("lammps_1_process", ["--n", str(n), "--steps", str(20 * steps)], "lammps"),
            ("lammps_2_processes", ["--n", str(n), "--steps", str(20 * steps), "--processes",
                                    "2"], "lammps"),
            ("wetjax_dry", ["--n", str(n), "--steps", str(steps), *one], None),
            ("wetjax_dry_all_threads", ["--n", str(n), "--steps", str(steps)], None),
            ("wetjax_dry_f32", ["--n", str(n), "--steps", str(steps), "--dtype", "float32",
                                *one], None),
            # the mixed mode: float64 state, float32 pair arithmetic (Scene dtype "mixed")
            ("wetjax_dry_mixed", ["--n", str(n), "--steps", str(steps), "--dtype", "mixed",
                                  *one], None),
            ("wetjax_wet", ["--n", str(n), "--steps", str(steps), "--wet", "1", *one], None),
            ("wetjax_wet_mixed", ["--n", str(n), "--steps", str(steps), "--wet", "1", "--dtype",
                                  "mixed", *one], None),
            # the same two without the fast path's two-level slots (they start at 2000 disks)
            ("wetjax_dry_dense_slots", ["--n", str(n), "--steps", str(steps), "--dense-slots",
                                        "1", *one], None),
            ("wetjax_wet_dense_slots", ["--n", str(n), "--steps", str(steps), "--wet", "1",
                                        "--dense-slots", "1", *one], None),
            ("wetjax_wet_averaged", ["--n", str(n), "--steps", str(steps // 20 * 20), "--wet",
                                     "1", "--averaged", "1", *one], None),
            ("wetjax_wet_f32", ["--n", str(n), "--steps", str(steps), "--wet", "1", "--dtype",
                                "float32", *one], None),
            ("jaxmd_dry", ["--n", str(n), "--steps", str(steps)], "jaxmd"),
            ("jaxmd_dry_f32", ["--n", str(n), "--steps", str(steps), "--dtype", "float32"],
             "jaxmd"),
            ("wetjax_dry_32_replicas_2_processes", ["--n", str(n), "--steps", str(steps),
                                                    "--replicas", "16", "--chunks", "3"],
             "processes"),
            ("wetjax_dry_mixed_32_replicas_2_processes", ["--n", str(n), "--steps", str(steps),
                                                          "--replicas", "16", "--chunks", "3",
                                                          "--dtype", "mixed"], "processes"),
            # float32 keeps the accuracy study's error bounds for this law (README, accuracy)
            ("wetjax_dry_f32_32_replicas_2_processes", ["--n", str(n), "--steps", str(steps),
                                                        "--replicas", "16", "--chunks", "3",
                                                        "--dtype", "float32"], "processes"),
            ("wetjax_dry_32_replicas_2_devices", ["--n", str(n), "--steps", str(max(200,
                                                  steps // 16)), "--replicas", "32"], two),
        ]
        for name, extra, kind in plan:
            if only and name not in only:
                continue
            if kind == "lammps" and not have_lammps:
                continue
            if n > 6000 and ("f32" in name or "replicas" in name or "threads" in name):
                continue
            case = kind if kind in ("jaxmd", "lammps") else "wetjax"
            env = kind if isinstance(kind, dict) else None
            if kind == "processes":
                row = run_processes(extra, 2)
            else:
                row = run_case([case, *extra], env)
            if row is None:
                continue
            row["name"] = name
            rows.append(row)
            print(f"{name:34s} N={n:6d}: {row['ns_per_disk_step']:8.1f} ns/disk-step, "
                  f"{row['disk_steps_per_s']:.3g} disk-steps/s, compile {row['compile_s']:.1f} s,"
                  f" peak {row['peak_mib'] or 0:.0f} MiB", flush=True)
    import jax

    out = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} CPU",
           "command": "python benchmarks/compare.py" + (f" --sizes {args.sizes}"
                                                        if args.sizes != "506" else "")
           + (f" --only {args.only}" if only else ""),
           "date": time.strftime("%Y-%m-%d"), "rows": rows}
    results.write_json(args.out, out)
    if args.sizes == "506" and not only:
        write_readme(out)
    elif args.sizes != "506":
        write_cost_growth(out)
    return 0


def write_cost_growth(out) -> None:
    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    import reporting

    rows = out["rows"]
    base = {r["name"]: r["ns_per_disk_step"] for r in rows if r["n"] == min(x["n"] for x in rows)}
    lines = [f"Generated by `{out['command']}` on {out['machine']}, {out['date']}:", "",
             "| run | N | ns per disk-step | relative to the smallest N | rebuilds per 1000 steps |"
             " compile s | peak MiB |", "|---|---|---|---|---|---|---|"]
    def shown(value, digits):
        return "-" if value is None else f"{value:.{digits}f}"

    for r in rows:
        rel = r["ns_per_disk_step"] / base[r["name"]] if r["name"] in base else float("nan")
        lines.append(f"| {r['name']} | {r['n']} | {r['ns_per_disk_step']:.1f} | {rel:.2f}x | "
                     f"{shown(r.get('rebuilds_per_1000_steps'), 1)} | "
                     f"{shown(r['compile_s'] if r['code'] != 'LAMMPS' else None, 1)} | "
                     f"{shown(r['peak_mib'], 0)} |")
    reporting.replace_readme_block("cost-growth", "\n".join(lines), title="Cost growth with N")


def write_readme(out) -> None:
    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    import reporting

    ref = {r["name"]: r for r in out["rows"]}
    lam = ref.get("lammps_1_process")
    jmd = ref.get("jaxmd_dry")
    lines = [f"Generated by `{out['command']}` on {out['machine']}, {out['date']} (N = 506 "
             "bidisperse disks at phi = 0.70, F = eps delta^0.5, A = 1e3, NVE, dt = 1e-4; "
             "compile excluded; every row its own process):", "",
             "| run | ns per disk-step | disk-steps/s | vs LAMMPS (1 process) | vs jax-md "
             "(float64) | compile s | peak MiB |", "|---|---|---|---|---|---|---|"]
    for r in out["rows"]:
        vs_l = f"{r['ns_per_disk_step'] / lam['ns_per_disk_step']:.1f}x" if lam else "n/a"
        vs_j = f"{r['ns_per_disk_step'] / jmd['ns_per_disk_step']:.2f}x" if jmd else "n/a"
        peak = f"{r['peak_mib']:.0f}" if r.get("peak_mib") else "-"
        lines.append(f"| {r['name']} | {r['ns_per_disk_step']:.1f} | {r['disk_steps_per_s']:.3g}"
                     f" | {vs_l} | {vs_j} | {r['compile_s']:.1f} | {peak} |")
    lines.append("")
    lines.append("Ratios are time per disk-step relative to the peer (lower is faster); the "
                 "ensemble and two-process rows are aggregate throughput.")
    reporting.replace_readme_block("compare", "\n".join(lines), title="Speed against peers")


if __name__ == "__main__":
    from wetjax.io.results import exit_code

    sys.exit(exit_code(main, "compare.py"))
