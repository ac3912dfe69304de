"""Parts rupture (F_s against S_c as one batched down ramp, Fig. 4.27), rupture_dwell and
rupture_dwell_thesis (the same with longer dwells) and phase (F_s and F_f against phi, and the
S_c = 0.05 solidification line, Fig. 4.26)."""

from __future__ import annotations

import json
import os
import time

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax import driven_box as box
from wetjax.io.results import OutputExistsError

from .analysis import THESIS, brackets_json
from .common import (
    base_fields,
    command,
    down_ramp,
    finish_part,
    fs_guess,
    log_line,
    part_files,
    prepare,
    write_part,
)


def part_rupture(args, s) -> dict:
    sc = np.asarray(s["rupture_separations"], float)
    prepared = prepare(s, [0], rupture_separation=float(sc.max()))
    replicas = [prepared[0]] * len(sc)
    start = 1.8 * THESIS["F_s"] * (sc / 0.01) ** THESIS["xi"]
    t0 = time.time()
    res, flips = down_ramp(args, s, replicas, start, s["rupture_factor"], s["rupture_dwell"],
                           extra_params={"rupture_separation": sc})
    out = {**base_fields(s, prepared[0]), "setting": args.setting,
           "command": command(args, "rupture"), "wall_s": time.time() - t0,
           "rupture_separation": sc, "values": res.values, "fluid": res.fluid,
           "F_s": brackets_json(flips)}
    ok = [k for k, b in enumerate(flips) if b is not None and b.low != b.high]
    if len(ok) >= 3:
        fit = box.power_law(sc[ok], [flips[k].value for k in ok],
                            [flips[k].error for k in ok])
        out["xi_sweep"] = fit._asdict()
    write_part(args.out, "rupture", out, _plot_rupture(out))
    return out


def part_rupture_dwell(args, s) -> dict:
    """Does the S_c scaling of F_s depend on the dwell? The rupture part's ramp again with a
    longer dwell (``rupture_check_dwell``), each S_c starting at ``rupture_check_start`` x the
    F_s the rupture part found (same seed, same factor): xi from both."""
    return _rupture_dwell(args, s, s["rupture_check_dwell"], "rupture_dwell")


def part_rupture_dwell_thesis(args, s) -> dict:
    """``rupture_dwell`` with the thesis's dwell (``rupture_thesis_dwell``, 1e3 time units per
    plateau): is xi = 0.74 the long-dwell limit of the sweep? It starts from rupture_dwell's
    F_s where that part has run (the closer dwell: fewer plateaus), else from rupture's."""
    ran = os.path.exists(part_files(args.out, "rupture_dwell")[0])
    base = "rupture_dwell" if ran else "rupture"
    return _rupture_dwell(args, s, s["rupture_thesis_dwell"], "rupture_dwell_thesis", base)


def _rupture_dwell(args, s, dwell: float, name: str, base: str = "rupture") -> dict:
    path = part_files(args.out, base)[0]
    if not os.path.exists(path):
        raise OutputExistsError(f"no {path}: run --parts {base} first")
    first = json.load(open(path))
    if first.get("setting") != args.setting:
        raise OutputExistsError(f"{path} is of the {first.get('setting')} setting: run --parts "
                                f"{base} at this setting first")
    sc = np.asarray(first["rupture_separation"], float)
    found = list(first["F_s"])
    if any(b is None for b in found):
        raise OutputExistsError(f"{path} has S_c values without F_s: nothing to start from")
    start = s["rupture_check_start"] * np.array([b["high"] for b in found])
    prepared = prepare(s, [0], rupture_separation=float(sc.max()))
    t0 = time.time()
    res, flips = down_ramp(args, s, [prepared[0]] * len(sc), start, s["rupture_factor"],
                           dwell, extra_params={"rupture_separation": sc})
    out = {**base_fields(s, prepared[0]), "setting": args.setting,
           "command": command(args, name), "wall_s": time.time() - t0,
           "rupture_separation": sc, "dwell": dwell,
           "first_part": base, "first_dwell": first.get("dwell", s["rupture_dwell"]),
           "start": start,
           "values": res.values, "fluid": res.fluid, "F_s": brackets_json(flips),
           "first_F_s": found, "first_xi_sweep": first.get("xi_sweep")}
    # a replica solid on the first plateau: its F_s lies above the start (a lower bound only)
    out["started_solid"] = [bool(b is not None and b.low == b.high) for b in flips]
    ok = [k for k, b in enumerate(flips) if b is not None and b.low != b.high]
    if len(ok) >= 3:
        out["xi_sweep"] = box.power_law(sc[ok], [flips[k].value for k in ok],
                                        [flips[k].error for k in ok])._asdict()
    write_part(args.out, name, out, _plot_rupture(out))
    return out


def _plot_rupture(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 4))
    sc = np.asarray(out["rupture_separation"])
    rows = [(sc[k], b) for k, b in enumerate(out["F_s"]) if b is not None]
    ax.errorbar([r[0] for r in rows], [r[1]["value"] for r in rows],
                [r[1]["error"] for r in rows], fmt="o", label="F_s (down ramp)")
    grid = np.logspace(np.log10(sc.min()), np.log10(sc.max()), 20)
    ax.plot(grid, THESIS["F_s"] * (grid / 0.01) ** 0.74, "k:", label="thesis slope 0.74")
    if "xi_sweep" in out:
        f = out["xi_sweep"]
        ax.plot(grid, f["prefactor"] * grid ** f["exponent"], "C0-",
                label=f"fit xi = {f['exponent']:.3f} +- {f['exponent_error']:.3f}")
    ax.set(xscale="log", yscale="log", xlabel="S_c", ylabel="F_s", title="Fig. 4.27")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def part_phase(args, s) -> dict:
    out = {"setting": args.setting, "command": command(args, "phase"), "dt": s["dt"],
           "L": s["phase_L"], "rows": []}
    t0 = time.time()
    wide = s["phase_wide_rupture"]
    for phi in s["phase_fractions"]:
        prepared = prepare(s, [0], width=s["phase_L"], phi=phi, rupture_separation=wide)
        sc = np.array([0.01, wide])
        start = 1.8 * fs_guess(phi) / s["phase_L"] * (sc / 0.01) ** THESIS["xi"]
        scene = prepared[0].scene
        params = prepared[0].params.replace(dt=s["dt"], rupture_separation=sc)
        state = wj.replicate(scene, prepared[0].state, 2)
        state = wj.run(scene, state, params.replace(drive_amplitude=1.5 * start),
                       box.steps_for(100.0, s["dt"]), progress=args.progress).state
        average = box.box_average(s["dt"], s["phase_dwell"] / 2)
        dwell = box.steps_for(s["phase_dwell"], s["dt"], average.window)
        values = start[None, :] * s["phase_factor"] ** np.arange(40)[:, None]
        plateaus = []
        out["in_progress"] = {"phi": phi, "rupture_separation": sc, "plateaus": plateaus}

        def on_plateau(leg, k, p, phi=phi, plateaus=plateaus):
            # every plateau goes to the JSON at once: a stopped run keeps what it measured
            plateaus.append({"leg": leg, "F0": np.asarray(p.values[k]),
                             "fluid": np.asarray(p.fluid[k])})
            log_line(f"phase {phi} {leg} {k}: {np.asarray(p.values[k])} {np.asarray(p.fluid[k])}")
            write_part(args.out, "phase", out)

        loop = box.hysteresis_loop(scene, state, params, values, dwell, average,
                                   up_factor=1 / s["phase_factor"],
                                   up_plateaus=s["phase_up_plateaus"],
                                   progress=args.progress, on_plateau=on_plateau)
        del out["in_progress"]
        row = {"phi": prepared[0].area_fraction, "N": prepared[0].n,
               "rupture_separation": sc, "solidify": brackets_json(loop.solidify),
               "fluidize": brackets_json(loop.fluidize),
               "started_fluid": np.asarray(loop.down.fluid)[0]}
        out["rows"].append(row)
        write_part(args.out, "phase", out)
    return finish_part(args.out, "phase", out, t0, _plot_phase)


def _plot_phase(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(6, 4.5))
    L = out["L"]
    ax.plot([0.70, 0.82], [THESIS["FsL_070"], THESIS["FsL_082"]], "k*", ms=10,
            label="thesis F_s L, S_c = 0.01 (Table 4.3)")
    for key, k, style, label in (("solidify", 0, "bo", "F_s L, S_c = 0.01"),
                                 ("fluidize", 0, "r^", "F_f L, S_c = 0.01"),
                                 ("solidify", 1, "gs", "F_s L, S_c = 0.05"),
                                 ("fluidize", 1, "mv", "F_f L, S_c = 0.05")):
        pts = [(r["phi"], r[key][k]) for r in out["rows"] if r[key][k] is not None]
        ax.errorbar([p[0] for p in pts], [p[1]["value"] * L for p in pts],
                    [p[1]["error"] * L for p in pts], fmt=style, label=label)
    ax.set(xlabel="phi", ylabel="F0 L", yscale="log", title="Fig. 4.26")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig

