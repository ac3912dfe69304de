"""Command line: ``wetjax demo`` (the built-in default scene of :mod:`wetjax.studies.demo`, end
to end, with a figure), ``wetjax run|sweep FILE`` (scene files), ``wetjax examples``,
``wetjax render RUN``, ``wetjax validate FILE``. The command line is an application: it confines
itself to its cores (``--cores``) and switches JAX to 64-bit mode for float64 scenes, which
``import wetjax`` does not do. The engine (jax, jax-md) is imported only by the commands that
run something, so ``--help``, ``--version`` and ``examples`` answer at once.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import sys
import time
import tomllib
from importlib.metadata import PackageNotFoundError, version

from .errors import (
    InvalidInputError,
    LostBridgeError,
    RunFailedError,
    UnstableRunError,
    WetjaxError,
)
from .parallel import cores


def _engine():
    """JAX in 64-bit mode for a command that runs something: an application, unlike the
    library, may set JAX's global mode, and scene files default to float64 (float32 scenes run
    in single precision regardless)."""
    import jax

    jax.config.update("jax_enable_x64", True)


def demo(out_dir: str = "demo", quick: bool = True, force: bool = False) -> dict:
    """Run the built-in default scene (:mod:`wetjax.studies.demo`), draw its snapshots into
    ``out_dir/demo_pile.png`` and write what it measured to ``out_dir/demo_pile.json``. Files
    of an earlier run there are replaced only with ``force`` (checked before the run)."""
    from .io.results import ResultFiles

    files = ResultFiles(force)
    png, js = (os.path.join(out_dir, f"demo_pile.{ext}") for ext in ("png", "json"))
    files.check(png, js)  # before the engine is imported: a refusal answers at once
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .io import render
    from .studies.demo import SNAPSHOTS, run_demo

    _engine()
    results, cases = run_demo(quick)
    # one column per case, one row per time, a common height: panels to scale, no gaps
    states = [s for name in ("dry", "wet") for s in cases[name].states]
    top = max(float(np.max(np.asarray(s.position)[:, 1] + np.asarray(s.radius))) for s in states)
    width = cases["dry"].scene.boundary.width
    panel = 5.4 * (top + 0.5) / width
    fig, axes = plt.subplots(SNAPSHOTS, 2, figsize=(11.0, panel * SNAPSHOTS + 1.0),
                             sharex=True, sharey=True, squeeze=False)
    for col, name in enumerate(("dry", "wet")):
        case = cases[name]
        for row, s in enumerate(case.states):
            ax = render.draw(axes[row, col], case.scene, s,
                             title=f"{name}  t = {float(s.time):.2f}")
            ax.set_ylim(0, top + 0.5)
            if row and ax.get_legend() is not None:
                ax.get_legend().remove()  # the colours once per column
            if row < SNAPSHOTS - 1:
                ax.set_xlabel("")
    fig.suptitle("Three-layer isostatic pile at 80 deg, g = 1: dry (left) moves as a whole, "
                 "wet (right) fails at the floor bridges", fontsize=10)
    fig.tight_layout()
    files.save_figure(fig, png, dpi=110)
    plt.close(fig)
    files.write_json(js, results, indent=2)
    return results


EXAMPLES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "jobs", "examples")


def examples() -> dict[str, str]:
    """Built-in scene files: name -> path."""
    return {f[:-5]: os.path.join(EXAMPLES, f) for f in sorted(os.listdir(EXAMPLES))
            if f.endswith(".toml")}


def _scene_path(name: str, say=None) -> str:
    """The scene file ``name`` names: a file here (``name`` or ``name.toml``) before a built-in
    example of that name; ``say`` gets a line when both exist (which one was used)."""
    builtin = examples()
    for local in (name, f"{name}.toml"):
        if os.path.isfile(local):
            if name in builtin and say is not None:
                say(f"using the local file {local} (not the built-in example {name!r})")
            return local
    if name in builtin:
        return builtin[name]
    raise InvalidInputError(f"no scene file {name!r} (and no built-in example of that name; "
                            f"examples: {sorted(builtin)})")


def _say(line: str) -> None:
    print(f"wetjax: {line}", file=sys.stderr)


def _parse_sweep(items: list[str]) -> dict:
    from .jobs import scenefile

    sweep = {}
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not values:
            raise scenefile.SceneFileError(f"sweep.{key}",
                                           "write KEY=V1,V2,... on the command line")
        try:
            parsed = [int(v) if key == "seed" else float(v) for v in values.split(",")]
        except ValueError:
            raise scenefile.SceneFileError(f"sweep.{key}",
                                 f"values must be numbers, got {values!r}") from None
        sweep[key] = parsed
    return sweep


def _prechecked(name: str) -> str:
    """The scene file's path, after the checks that need no engine (a missing file, broken
    TOML, an unknown table, key or parameter: answered before JAX is imported)."""
    from .jobs import schema

    path = _scene_path(name, _say)
    schema.precheck(schema.read(path))
    return path


def _run(args, sweep: dict | None = None) -> int:
    path = _prechecked(args.scene)
    from .jobs import scenefile

    _engine()
    spec = scenefile.load(path)
    if sweep:
        merged = dict(spec.sweep)
        merged.update(sweep)
        spec = scenefile.from_dict({**spec.to_dict(), "sweep": merged})
    # the scene file is valid: now the engine (jax-md) is worth loading
    import numpy as np

    from .jobs import job
    out = args.out or os.path.join("runs", spec.name)
    args.out_dir = out  # for the one line of a Ctrl-C
    t0 = time.perf_counter()
    if getattr(args, "cluster", None):
        return _run_on_cluster(args, spec, out, t0)
    notes: list[str] = []
    try:
        with _stop_on_ctrl_c() as stop:
            res = job.run_job(spec, out, resume=args.resume or args.extend, force=args.force,
                              extend=args.extend, progress=not args.quiet, notes=notes,
                              placement=cores.CHOSEN.get("how"), stop=stop)
    finally:
        for note in notes:
            print(f"wetjax: {note}", file=sys.stderr)
    wall = time.perf_counter() - t0
    if not args.quiet:
        print(f"{spec.name}: {len(spec.sweep_points())} replica(s), t = "
              f"{float(np.max(np.asarray(res.state.time))):.4g} in {wall:.1f} s; outputs in {out}/"
              f" (run.h5, snapshots*.xyz, checkpoint.npz, scene.toml)")
    return 0


@contextlib.contextmanager
def _stop_on_ctrl_c():
    """The first Ctrl-C sets a flag the job reads after each chunk (it then checkpoints and
    stops: a KeyboardInterrupt raised inside XLA, h5py or a garbage-collector callback can be
    lost or leave a file half written); a second one interrupts at once."""
    pressed = []

    def handler(signum, frame):
        if pressed:
            raise KeyboardInterrupt
        pressed.append(True)
        if sys.stderr.isatty():
            sys.stderr.write("\n^C: stopping after this chunk (Ctrl-C again stops now)\n")

    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread: leave interrupts as they are
        yield None
        return
    try:
        yield lambda: bool(pressed)
    finally:  # None: the previous handler was not installed from Python
        signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)


def _run_on_cluster(args, spec, out: str, t0: float) -> int:
    """Every sweep point as a task of a Dask cluster (``--cluster ADDRESS`` or ``local``)."""
    if args.extend:
        raise InvalidInputError("--extend is not available with --cluster: extend each "
                                "replica's folder with `wetjax run --extend`")
    from .jobs import job
    from .parallel import cluster

    job.check_folder(out, args.resume, args.force)  # refuse before starting any cluster
    local = None
    try:
        if args.cluster == "local":
            local = cluster.local_cluster()
            target = local.scheduler_address  # a client of run_sweep's own, closed first
        else:
            target = args.cluster
        done = cluster.run_sweep(spec, out, target, resume=args.resume, force=args.force)
    finally:
        if local is not None:
            local.close()
    if not args.quiet:
        resumed = sum(d["resumed"] for d in done)
        print(f"{spec.name}: {len(done)} replica(s) on the cluster ({resumed} resumed from a "
              f"checkpoint), up to t = {max(d['time'] for d in done):.4g} in "
              f"{time.perf_counter() - t0:.1f} s; outputs in {out}/replica-*/ (index: "
              f"{out}/sweep.json)")
    return 0


def _render(args) -> int:
    # every input check before the engine is imported: they answer at once
    if not os.path.exists(os.path.join(args.run, "scene.toml")):
        raise InvalidInputError(f"{args.run} is not a run folder (no scene.toml in it)")
    if not os.path.exists(os.path.join(args.run, "run.h5")):
        raise InvalidInputError(f"{args.run} has no run.h5: the run wrote no frames yet")
    if args.mp4 and shutil.which("ffmpeg") is None:
        raise InvalidInputError("--mp4 needs ffmpeg on the PATH (nothing was written); use "
                                "--gif, or install ffmpeg")
    from .io import outputs, render
    from .jobs import job, scenefile

    _engine()
    spec = scenefile.load(os.path.join(args.run, "scene.toml"))
    points = spec.sweep_points()
    # the boundary the job stored; a folder from before rebuilds it from the scene file
    boundary = job.read_boundary(args.run) or job.boundary_and_particles(spec, points)[0]
    if len(points) > 1 and not 0 <= args.replica < len(points):
        raise InvalidInputError(f"--replica {args.replica}: the sweep has replicas "
                                f"0..{len(points) - 1}")
    frames, records = outputs.read_h5md(os.path.join(args.run, "run.h5"),
                                        None if len(points) == 1 else args.replica)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    if frames:
        height = render.frame_height(boundary)
        fig, ax = plt.subplots(figsize=(8, 8 * height / boundary.width + 0.6))
        last = frames[-1]
        label = ("" if len(points) == 1 else
                 f", replica {args.replica} ({outputs.parameter_label(points[args.replica])})")
        sc = float(spec.stage_params()[-1].rupture_separation) if spec.forces.get(
            "bridges", "none") != "none" else None
        render.draw_frame(ax, boundary, last["position"], last["radius"], last["mobile"],
                          last["bridges"], velocity=last["velocity"] if args.velocities else None,
                          title=f"{spec.name}{label}, t = {last['time']:.3g}",
                          rupture_separation=sc)
        path = os.path.join(args.run, "snapshot.png")
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    if args.gif:
        written.append(render.movie(os.path.join(args.run, "movie.gif"), boundary, frames,
                                    velocities=args.velocities))
    if args.mp4:
        written.append(render.movie(os.path.join(args.run, "movie.mp4"), boundary, frames,
                                    velocities=args.velocities))
    if args.profiles:
        averaged = outputs.read_averages(os.path.join(args.run, "run.h5"))
        recorded = any(k in records for k in render.PROFILES)
        if not recorded and not any(k.startswith("profile_") for k in averaged):
            raise InvalidInputError("no profiles recorded or averaged in this run: add "
                                    "profile_* observables to [record] or [average]")
        title = f"{spec.name}, all stages"
        label = f", replica {args.replica} {points[args.replica]}" if len(points) > 1 else ""
        if recorded:
            if len(points) > 1:  # the chosen replica's rows of (frames, replicas, ...)
                records = {k: v if k == "time" else v[:, args.replica]
                           for k, v in records.items() if not k.startswith("average_")}
            written.append(render.profiles(os.path.join(args.run, "profiles.png"), records,
                                           title=title + label,
                                           axis_label="xy"[spec.record_profile_axis]))
        if any(k.startswith("profile_") for k in averaged):
            written.append(render.averaged_profiles(
                os.path.join(args.run, "averaged_profiles.png"), averaged,
                replica=args.replica if len(points) > 1 else None,
                title=f"{spec.name}{label}"))
    job.record_files(args.run, [os.path.basename(p) for p in written])
    print("wrote " + ", ".join(written))
    return 0


def _use_cores(choice: str) -> None:
    """Confine the command to its cores (``WETJAX_CORES``, applied at ``import wetjax``, wins).
    The command line imports the engine only after this, so XLA sizes its thread pool for these
    cores when it starts; from Python (``main([...])``), after JAX has started, it pins every
    thread."""
    if choice == "all" or os.environ.get(cores.ENVIRONMENT):
        return
    cores.use_cores(cores.parse(choice))


def _version() -> str:
    try:
        return version("wetjax")
    except PackageNotFoundError:
        return "unknown (not installed as a distribution)"


CORES_HELP = ("CPU cores to run on: 'one' (default: the first available core; XLA's CPU "
              "runtime is faster on one core than spread over two, see "
              "wetjax.parallel.cores), a comma-separated list, or 'all' (XLA's default "
              "threading)")


def _parser() -> argparse.ArgumentParser:
    """The command line's parser: one subcommand per job, each with its own description."""
    parser = argparse.ArgumentParser(
        prog="wetjax", description="wetjax: simulate wet granular matter in 2D (soft disks held "
        "together by capillary bridges). Run the built-in demo, run or sweep a scene file, "
        "check one, list the examples, or draw a run folder.",
        epilog="`wetjax COMMAND --help` describes each command; scene files are documented in "
        "wetjax/jobs/scenefile.py and the README.")
    parser.add_argument("--version", action="version", version=f"wetjax {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true",
                        help="show the Python traceback of an error instead of one line")
    p_demo = sub.add_parser("demo", help="run the built-in default scene and write a figure",
                            parents=[common], description="A dry and a wet three-layer pile "
                            "tilted to 80 deg (thesis Figs. 2.1-2.2): writes OUT/demo_pile.png "
                            "and OUT/demo_pile.json, and refuses to replace them without --force.")
    p_demo.add_argument("--out", default="demo", help="output folder (default demo/)")
    p_demo.add_argument("--force", action="store_true",
                        help="replace demo_pile.png and .json of an earlier run in --out")
    p_demo.add_argument("--full", action="store_true", help="longer run (t = 10)")
    p_demo.add_argument("--cores", default="one", help=CORES_HELP)
    _add_run_parsers(sub, common)
    _add_inspection_parsers(sub, common)
    return parser


def _add_run_parsers(sub, common) -> None:
    """``run`` and ``sweep``."""
    descriptions = {
        "run": "Run a scene file (or a built-in example by name) into an output folder: run.h5, "
               "snapshots.xyz, checkpoints, log.txt. --resume continues from the last "
               "checkpoint bit for bit; Ctrl-C keeps it.",
        "sweep": "Run a scene file over the cartesian product of KEY=V1,V2,... values as one "
                 "batched program (or, with --cluster, as tasks of a Dask cluster)."}
    for name, text in (("run", "run a scene file (or a built-in example by name)"),
                       ("sweep", "run a scene file over KEY=V1,V2 values as one batched program")):
        p = sub.add_parser(name, help=text, parents=[common], description=descriptions[name])
        p.add_argument("scene", help="scene file (.toml) or built-in example name")
        if name == "sweep":
            p.add_argument("values", nargs="+", help="e.g. gravity=0.5,1.0 seed=0,1,2")
        p.add_argument("--out", help="output folder (default runs/<scene name>)")
        p.add_argument("--resume", action="store_true",
                       help="continue from the output folder's last checkpoint")
        p.add_argument("--force", action="store_true",
                       help="replace the files of an earlier run in the output folder")
        p.add_argument("--extend", action="store_true",
                       help="continue a run whose scene file now has a longer last stage")
        p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
        p.add_argument("--cores", default="one", help=CORES_HELP)
        if name == "sweep":
            p.add_argument("--cluster", metavar="ADDRESS",
                           help="run every sweep point as a task of a Dask cluster: a scheduler "
                           "address (tcp://host:8786) or 'local' (one worker per core); outputs "
                           "in OUT/replica-<k>/ (needs pip install -e \".[cluster]\")")


def _add_inspection_parsers(sub, common) -> None:
    """``validate``, ``examples`` and ``render``."""
    p_v = sub.add_parser("validate", help="check a scene file completely without running it",
                         parents=[common], description="Every check a run makes before it "
                         "starts (keys, parameters, disks, overlaps, the time-step guard), and "
                         "what the file would run; nothing is compiled or written.")
    p_v.add_argument("scene", help="scene file (.toml) or built-in example name")
    p_ex = sub.add_parser("examples", help="list the built-in scene files, or print one",
                          parents=[common], description="List the built-in scene files, print "
                          "one, or copy it (--write) to edit.")
    p_ex.add_argument("name", nargs="?")
    p_ex.add_argument("--write", help="copy the example into this folder")
    p_ex.add_argument("--force", action="store_true", help="replace a file of that name")
    p_r = sub.add_parser("render", help="pictures of a finished run folder", parents=[common],
                         description="snapshot.png of the last frame (colours: bridged, "
                         "unbridged, immobile), and on request movie.gif / movie.mp4 and the "
                         "profiles, from a run folder's files (nothing is re-simulated).")
    p_r.add_argument("run", help="the output folder of `wetjax run`")
    p_r.add_argument("--gif", action="store_true", help="movie.gif of the snapshots")
    p_r.add_argument("--mp4", action="store_true", help="movie.mp4 (needs ffmpeg)")
    p_r.add_argument("--profiles", action="store_true", help="profiles.png of the records")
    p_r.add_argument("--velocities", action="store_true", help="draw velocity arrows")
    p_r.add_argument("--replica", type=int, default=0, help="which replica of a sweep")


def main(argv: list[str] | None = None) -> int:
    """The ``wetjax`` command: its exit code (0 done, 1 a failed run, 2 bad input, 3 an
    unstable run, 130 interrupted, 141 a closed output pipe)."""
    args = _parser().parse_args(argv)
    try:
        # with --cluster the workers are the cluster's (local ones get a core each)
        _use_cores("all" if getattr(args, "cluster", None) else getattr(args, "cores", "all"))
        return COMMANDS[args.command](args)
    except KeyboardInterrupt:
        if getattr(args, "debug", False):
            raise
        print(f"wetjax: {_interrupted(args)}", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`wetjax examples | head`)
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 -- the interpreter's flush at exit
        except OSError:
            pass
        if getattr(args, "command", None) == "examples":
            return 0  # a listing cut short is what the reader asked for
        print("wetjax: the output pipe closed; what the command wrote before is kept (a run: "
              "its last checkpoint, --resume continues)", file=sys.stderr)
        return 141  # 128 + SIGPIPE, as a shell pipeline reports it
    except Exception as err:  # noqa: BLE001 -- one line and an exit code; --debug: traceback
        if getattr(args, "debug", False):
            raise
        print(f"wetjax: error: {_one_line(err)}", file=sys.stderr)
        return _exit_code(err)


def _validate(args) -> int:
    path = _prechecked(args.scene)
    from .jobs import scenefile

    _engine()
    spec = scenefile.load(path)
    from .jobs import job

    for line in job.validate(spec):
        print(line)
    return 0


def _examples(args) -> int:
    ex = examples()
    if args.name is None:
        for name, path in ex.items():
            with open(path, "rb") as f:
                meta = tomllib.load(f).get("scene", {})
            print(f"{name:18s} {meta.get('description', '')}")
        return 0
    path = _scene_path(args.name)
    if args.write:
        target = os.path.join(args.write, os.path.basename(path))
        if os.path.exists(target) and not args.force:
            raise InvalidInputError(f"{target} exists (an edited copy?); --force replaces it")
        os.makedirs(args.write, exist_ok=True)
        shutil.copy(path, target)
        print(f"wrote {target}")
    else:
        print(open(path).read())
    return 0


def _interrupted(args) -> str:
    """The one line of a Ctrl-C: what the run kept and how it continues."""
    out = getattr(args, "out_dir", None)
    if args.command not in ("run", "sweep") or out is None:
        return "interrupted"
    ckpt = os.path.join(out, "checkpoint.npz")
    if not os.path.exists(ckpt):
        if os.path.isdir(out):
            return (f"interrupted before the first checkpoint: nothing to resume in {out}/; "
                    "run again with --force to start over")
        return "interrupted before the run started; nothing was written"
    from .io import checkpoint

    try:
        step = checkpoint.metadata(ckpt).get("global_step")
    except Exception:  # noqa: BLE001 -- a damaged checkpoint: --resume falls back to .prev
        step = None
    where = f" at step {step}" if step is not None else ""
    again = " ".join(["wetjax", args.command, args.scene, *getattr(args, "values", []),
                      "--out", out, "--resume"])
    return f"interrupted; the last checkpoint{where} is in {ckpt}: `{again}` continues from it"


def _one_line(err: BaseException) -> str:
    """What went wrong, in one line: the message, and the file for OS errors."""
    if isinstance(err, OSError) and not isinstance(err, WetjaxError):
        where = f" {err.filename}" if err.filename else ""
        return f"{err.strerror or type(err).__name__}:{where}"
    text = " ".join(str(err).split())
    return text if isinstance(err, WetjaxError) else f"{type(err).__name__}: {text}"


def _exit_code(err: BaseException) -> int:
    """2: bad input; 3: the run stopped (its last good state is on disk); 1: anything else."""
    if isinstance(err, InvalidInputError):
        return 2
    if isinstance(err, RunFailedError | UnstableRunError | LostBridgeError):
        return 3
    return 1


def _demo(args) -> int:
    res = demo(args.out, quick=not args.full, force=args.force)
    dry, wet = res["cases"]["dry"], res["cases"]["wet"]
    for name, case in (("dry", dry), ("wet", wet)):
        print(f"{name} pile, mean downhill displacement per layer:",
              {k: round(v, 3) for k, v in case["mean_displacement_per_layer"].items()})
    print("wet pile, bridges between layers at the start:", wet["bridges_between_layers_at_start"],
          "and at the end:", wet["bridges_between_layers_at_end"])
    print(f"wrote {args.out}/demo_pile.png and {args.out}/demo_pile.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())


# the subcommands: name -> function(args) -> exit code (looked up when called, so that a test
# may replace one)
COMMANDS = {"run": lambda args: _run(args),
            "sweep": lambda args: _run(args, _parse_sweep(args.values)),
            "render": lambda args: _render(args), "validate": lambda args: _validate(args),
            "examples": lambda args: _examples(args), "demo": lambda args: _demo(args)}
