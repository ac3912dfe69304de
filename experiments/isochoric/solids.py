"""The solids the parts start from: the loop's down ramp until every seed is solid
(:func:`freeze`), stored as ``isochoric_solids_L<L><tag>.npz`` in the output folder, and read
back at the same setting and box size (:func:`stored_solids`, :func:`solids_for`)."""

from __future__ import annotations

import os

import numpy as np

import wetjax as wj
from wetjax import driven_box as box

from .analysis import brackets_json
from .common import RESULTS, base_fields, box_scene, log_line, prepare, write_part


def solids_path(folder: str, width: float, tag: str = "") -> str:
    return os.path.join(folder, f"isochoric_solids_L{width:g}{tag}.npz")


def freeze(args, s, seeds, out: dict, part: str, width: float | None = None,
           dwell: float | None = None, tag: str = ""):
    """The loop's way into the solid: prepare, fluidize, step F0 down (loop steps and dwell,
    loads scaled by L_loop / L, since F ~ 1/L) until every seed is solid. Returns (scene,
    params, down ramp) or None (written to ``out``) where a seed never froze; the solids go to
    ``isochoric_solids_L<L><tag>.npz`` (a checkpoint) for the statics and vibration parts.
    ``dwell``: the plateaus' length (default the loop's)."""
    width = width or s["L"]
    dwell_time = dwell or s["loop_dwell"]
    RESULTS.check(solids_path(args.out, width, tag))  # before the work, not after it
    scale = s["L"] / width
    prepared = prepare(s, seeds, width=width)
    scene = prepared[0].scene
    params = prepared[0].params.replace(dt=s["dt"])
    state = wj.replicate(scene, [p.state for p in prepared])
    state = wj.run(scene, state, params.replace(drive_amplitude=s["loop_fluidize"] * scale),
                   box.steps_for(s["loop_fluidize_time"], s["dt"]), progress=args.progress).state
    average = box.box_average(s["dt"], dwell_time / 2,
                              quantities=box.SCALARS + ("granular_temperature",))
    dwell = box.steps_for(dwell_time, s["dt"], average.window)
    out.update({**base_fields(s, prepared[0]), "dwell": dwell_time,
                "down_step": s["loop_down_step"], "seeds": len(seeds)})

    def log(k, partial):
        log_line(f"down F0 = {partial.values[k]:.4g}: fluid {np.asarray(partial.fluid[k])}")

    down = box.ramp_until(scene, state, params,
                          scale * wj.ramp_values(s["loop_start"], s["loop_lowest"],
                                                 -s["loop_down_step"]),
                          dwell, average, fluid=False, progress=args.progress, on_plateau=log)
    if np.any(np.asarray(down.fluid)[-1]):
        out["error"] = "the down ramp did not freeze every seed"
        return None
    last = down.averages[-1]
    out["solid_at"] = float(down.values[-1])
    # a seed solid on the first plateau froze between the fluidizing load and that plateau
    out["solidify"] = brackets_json(box.first_flips(down, to_fluid=False,
                                                    before=scale * s["loop_fluidize"]))
    out["solid"] = {k: np.asarray(last.mean[k])[..., -1] for k in
                    ("bridges_per_disk", "kinetic_energy", "granular_temperature",
                     "rupture_rate", "delta_vy", "stretched_bridge_fraction")}
    # the solids themselves (bridges, stretched ones included), for the statics part
    wj.checkpoint.save(RESULTS.claim(solids_path(args.out, width, tag)), down.state,
                       {"setting": args.setting, "L": out["L"], "solid_at": out["solid_at"]})
    write_part(args.out, part, out)
    return scene, params, average, dwell, down


def stored_solids(s, args, width: float | None = None, tag: str = ""):
    """The solids of the last run at this setting and box size (and ``tag``), if any:
    (solid_at, [unbatched states])."""
    width = width or s["L"]
    path = solids_path(args.out, width, tag)
    if not os.path.exists(path):
        return None
    meta = wj.checkpoint.metadata(path)
    if meta.get("setting") != args.setting or float(meta.get("L", -1)) != width:
        return None
    state = wj.checkpoint.load(path, box_scene(width))
    return float(meta["solid_at"]), box.unbatch(state)


def solids_for(args, s, out: dict, part: str, seeds: int, width: float | None = None):
    """The stored solids at this setting and box size, or new ones frozen by :func:`freeze`
    (written to ``out``); None where a seed never froze."""
    stored = stored_solids(s, args, width)
    if stored is not None and len(stored[1]) >= seeds:
        name = os.path.basename(solids_path(args.out, width or s["L"]))
        out["solids"] = f"{name} (written by an earlier run at this setting)"
        return stored
    if freeze(args, s, range(seeds), out, part, width=width) is None:
        return None
    return stored_solids(s, args, width)

