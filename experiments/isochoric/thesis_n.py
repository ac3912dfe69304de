"""Parts thesis_n and thesis_n_more: the down ramp and the thesis's up leg at the thesis's
N = 506 in L = 18 (disks of mean diameter 0.744); thesis_n_more adds seeds one at a time into
one file that processes running different seeds share (:func:`merge_seed_run`)."""

from __future__ import annotations

import fcntl
import functools
import math
import os
import time

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax import driven_box as box
from wetjax import protocols

from .analysis import THESIS, combine, thesis_n_more_runs
from .common import (
    command,
    finish_part,
    load_part,
    log_line,
    part_files,
    prepare,
    scaled,
    write_part,
)
from .loop import plateaus_so_far, thesis_up_values


def part_thesis_n(args, s) -> dict:
    """Are F_s and F_f the disks' size? The thesis's N = 506 in L = 18 at phi = 0.70 needs
    disks of mean diameter 0.75 (the unit-disk packing of N = 506, L = 24.1, scaled down, as
    the dry part does): fluidize, the loop's down ramp with the thesis's dwell until every seed
    is solid (F_s), then the thesis's up leg from there (F_f). A, S_c and f_LB keep the
    thesis's values, so the bridges are relatively longer and the drive per area larger."""
    return run_thesis_n(args, s, range(s["thesis_n_seeds"]), "thesis_n")


def part_thesis_n_more(args, s) -> dict:
    """``thesis_n`` for further seeds (``thesis_n_more_seeds``, numbered after thesis_n's), in
    their own file: the summary pools every seed's brackets, so the seed spread of F_s and F_f
    at the thesis's N is measured without repeating the first run. Each seed runs alone and is
    stored as one entry of ``runs``; a later run (``--force``) keeps the stored seeds of the
    same setting, L and dwell that finished and runs only the missing ones (a file of one run, as an
    earlier version wrote, counts as one entry)."""
    first = s["thesis_n_seeds"]
    seeds = args.more_seeds or range(first, first + s["thesis_n_more_seeds"])
    runs = [r for r in thesis_n_more_runs(load_part(args.out, "thesis_n_more"))
            if same_seed_protocol(r, args, s) and "wall_s" in r]
    done = {seed for r in runs for seed in r.get("seed_numbers", [])}
    for seed in seeds:
        if seed in done:
            log_line(f"thesis_n_more: seed {seed} kept from the stored file")
            continue
        runs.append(run_thesis_n(args, s, [seed], "thesis_n_more", per_seed_file=True))
    return runs_file(args, "thesis_n_more", runs)


def same_seed_protocol(run: dict, args, s) -> bool:
    """Whether a stored per-seed run was made with this setting, dwell and L."""
    return (run.get("setting") == args.setting and run.get("dwell") == s["thesis_n_dwell"]
            and abs(run.get("L", 0.0) - s["L"]) < 1e-9)


def merge_seed_run(args, s, part: str, run: dict, plot=None) -> None:
    """Write ``run`` as its seeds' entry of the part's ``runs`` file, keeping every stored entry
    of the same protocol for other seeds, finished or still running. The read-merge-write
    holds a lock on the file, so processes running different seeds (``--more-seeds``) share
    one file without losing each other's entries."""
    path = part_files(args.out, part)[0]
    mine = set(run["seed_numbers"])
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        kept = [r for r in thesis_n_more_runs(load_part(args.out, part))
                if same_seed_protocol(r, args, s) and not mine & set(r.get("seed_numbers", []))]
        runs = sorted(kept + [run], key=lambda r: min(r.get("seed_numbers", [0])))
        whole = runs_file(args, part, runs)
        write_part(args.out, part, whole, plot(whole) if plot is not None else None)


def runs_file(args, name: str, runs: list[dict]) -> dict:
    return {"setting": args.setting, "command": command(args, name), "runs": runs,
            "wall_s": sum(r.get("wall_s", 0.0) for r in runs)}


def run_thesis_n(args, s, seeds, name: str, per_seed_file: bool = False) -> dict:
    """One run of the thesis_n protocol over ``seeds`` (batched). With ``per_seed_file`` the
    run is one entry of the part's ``runs`` file, beside the stored entries of other seeds."""
    t0 = time.time()
    out = {"setting": args.setting, "command": command(args, name)}
    if per_seed_file:
        def write(part, run, fig=None):
            merge_seed_run(args, s, part, run)

        def finish(part, run, t_start, plot):
            run["wall_s"] = time.time() - t_start
            merge_seed_run(args, s, part, run, plot)
            return run
    else:
        write = functools.partial(write_part, args.out)
        finish = functools.partial(finish_part, args.out)
    n_th = 506 * (s["L"] / 18.0) ** 2
    n_unit = protocols.disks_for(s["phi"], s["L"], 1.4)
    scale = math.sqrt(n_unit / n_th)
    seeds = list(seeds)
    big = prepare(s, seeds, width=s["L"] / scale)
    prepared = [scaled(p, scale, wet=True) for p in big]
    scene = prepared[0].scene
    params = prepared[0].params.replace(dt=s["dt"])
    state = wj.replicate(scene, [p.state for p in prepared])
    dwell = s["thesis_n_dwell"]
    average = box.box_average(s["dt"], dwell / 2,
                              quantities=box.SCALARS + ("granular_temperature",))
    dwell_steps = box.steps_for(dwell, s["dt"], average.window)
    out.update({"phi": prepared[0].area_fraction, "L": float(scene.boundary.width),
                "N": prepared[0].n, "mean_diameter": scale, "dt": s["dt"], "dwell": dwell,
                "seeds": len(seeds), "seed_numbers": seeds, "down_step": s["loop_down_step"]})
    state = wj.run(scene, state, params.replace(drive_amplitude=s["loop_fluidize"]),
                   box.steps_for(s["loop_fluidize_time"], s["dt"]), progress=args.progress).state
    def log(leg):
        def on_plateau(k, partial):
            out[leg] = plateaus_so_far(k, partial)
            log_line(f"N = {out['N']} {leg} F0 = {partial.values[k]:.4g}: fluid "
                     f"{np.asarray(partial.fluid[k])}")
            write(name, out)
        return on_plateau

    down = box.ramp_until(scene, state, params,
                          wj.ramp_values(s["loop_start"], s["thesis_n_lowest"],
                                         -s["loop_down_step"]),
                          dwell_steps, average, fluid=False, progress=args.progress,
                          on_plateau=log("down"))
    if np.any(np.asarray(down.fluid)[-1]):
        out["error"] = "the down ramp did not freeze every seed"
        return finish(name, out, t0, _plot_thesis_n)
    solid_at = float(down.values[-1])
    fs = [b for b in box.first_flips(down, to_fluid=False, before=s["loop_fluidize"])
          if b is not None]
    out["solid_at"] = solid_at
    out["F_s"] = combine(fs)
    up = box.ramp_until(scene, down.state, params.replace(drive_amplitude=solid_at),
                        thesis_up_values(solid_at, s["thesis_ramp_top"]), dwell_steps, average,
                        fluid=True, progress=args.progress, on_plateau=log("up"))
    ff = [b for b in box.first_flips(up, to_fluid=True, before=solid_at) if b is not None]
    if ff:
        out["F_f"] = combine(ff)
        out["F_f_over_F_s"] = out["F_f"]["value"] / out["F_s"]["value"]
    return finish(name, out, t0, _plot_thesis_n)


def _plot_thesis_n(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    runs = out.get("runs", [out])
    for k, run in enumerate(runs):
        for leg, mark in (("down", "v-"), ("up", "^-")):
            if leg not in run:
                continue
            v = np.asarray(run[leg]["values"], float)
            d = np.abs(np.asarray(run[leg]["delta_vy"], float).reshape(len(v), -1))
            numbers = run.get("seed_numbers", range(d.shape[1]))
            for r, seed in zip(range(d.shape[1]), numbers, strict=False):
                ax.plot(v, d[:, r], mark, color=f"C{k}", label=f"{leg}, seed {seed}")
    out = runs[0] if runs else out
    for key, ls in (("F_s", "--"), ("F_f", ":")):
        ax.axvline(THESIS[key], color="k", ls=ls, label=f"thesis {key}")
    ax.set(xlabel="F0", ylabel="|Delta v_y| (last window)",
           title=f"N = {out.get('N', '?')} in L = {out.get('L', 0):g} (mean diameter "
                 f"{out.get('mean_diameter', 0):.2f}), dwell {out.get('dwell', 0):g}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig

