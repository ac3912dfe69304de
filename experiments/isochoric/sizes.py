"""Parts sizes (F_s L at L = 18, 24, 30 by one down ramp, with longer dwells and seeds; Table
4.3, Fig. 4.28) and locality (the steady fluid at a fixed F0 L in two box sizes, by class of
local stress: sec. 4.5's argument behind F ~ 1/L)."""

from __future__ import annotations

import time

import matplotlib.pyplot as plt
import numpy as np

from wetjax import driven_box as box

from .analysis import LOCALITY_QUANTITIES, THESIS, jsonable, locality_comparison
from .common import (
    command,
    down_ramp,
    finish_part,
    load_part,
    log_line,
    part_files,
    prepare,
    write_part,
)
from .profiles import profile_run


def part_locality(args, s) -> dict:
    """Section 4.5's argument for F ~ 1/L: at a fixed F0 L every box has the same solid-state
    stress profile (eq. 4.6), so a local rheology gives the fluid the same temperature, shear
    rate, bridges and ruptures at the same local stress, whatever L. The steady fluid at the
    amplitudes ``locality_FL / L`` for each L in ``locality_sizes`` (one seed, one batched run
    per L, profiles of the last window), each profile averaged over the bins of three classes
    of local stress (``driven_box.by_local_stress``), and the largest L's class means over the
    smallest's. A ratio away from 1 is a non-local fluid: F_s L need not be constant."""
    t0 = time.time()
    out = {"setting": args.setting, "command": command(args, "locality"), "dt": s["dt"],
           "FL": s["locality_FL"], "duration": s["locality_duration"],
           "window": s["locality_window"], "runs": []}
    for L in s["locality_sizes"]:
        prepared = prepare(s, [0], width=L)[0]
        amps = np.asarray(s["locality_FL"], float) / L
        run = profile_run(args, s, prepared, amps, s["locality_duration"], s["locality_window"])
        classes = {}
        for q in LOCALITY_QUANTITIES:
            # the shear rate's sign follows the sine: its magnitude is the local rheology's
            values = np.asarray(run["profiles"][q], float)
            values = np.abs(values) if q == "profile_shear_rate" else values
            c = [box.by_local_stress(run["x"], L, values[r], run["profiles"][q + "_error"][r])
                 for r in range(len(amps))]
            classes[q] = {"mean": [k.mean for k in c], "error": [k.error for k in c]}
            edges, bins = c[0].edges, c[0].bins
        out["class_edges"] = edges
        out["runs"].append({
            "L": float(prepared.scene.boundary.width), "N": prepared.n,
            "phi": prepared.area_fraction, "amplitude": amps, "fluid": run["fluid"],
            "delta_vy": run["delta_vy"], "delta_vy_error": run["delta_vy_error"],
            "delta_vy_by_window": run["by_window"]["delta_vy"], "x": run["x"],
            "class_bins": bins, "classes": classes, "wall_s": run["wall_s"],
            "profiles": {q: run["profiles"][q] for q in LOCALITY_QUANTITIES}})
        log_line(f"locality L = {L:g}: fluid {np.asarray(run['fluid'])}, Delta v_y "
                 f"{np.round(np.asarray(run['delta_vy']), 3).tolist()} ({run['wall_s']:.0f} s)")
        write_part(args.out, "locality", out)
    out["comparison"] = locality_comparison(out)
    return finish_part(args.out, "locality", out, t0, _plot_locality)


def _plot_locality(out) -> plt.Figure:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for run in out["runs"]:
        x = np.asarray(run["x"], float) / run["L"]
        for k, fl in enumerate(out["FL"]):
            style = dict(ls="-" if k == 0 else "--", marker=".",
                         label=f"L = {run['L']:g}, F0 L = {fl:g}")
            for ax, q in zip(axes, ("profile_temperature", "profile_shear_rate"), strict=True):
                ax.plot(x, np.asarray(run["profiles"][q][k], float), **style)
    for ax, q in zip(axes, ("profile_temperature", "profile_shear_rate"), strict=True):
        ax.set(xlabel="x / L", ylabel=LOCALITY_QUANTITIES[q],
               title=f"{LOCALITY_QUANTITIES[q]} at a fixed F0 L (sec. 4.5)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def part_sizes(args, s) -> dict:
    """F_s L at each L by one protocol (a geometric down ramp, one seed), then some L again
    with longer dwells (``sizes_dwell_checks``: [L, dwell, start over the thesis's F_s[, seed]]):
    does F_s L depend on the dwell, or on the seed? A run continues the part's JSON where the
    protocol is the same (sizes and checks it measured are kept, not redone)."""
    out = {"setting": args.setting, "command": command(args, "sizes"), "phi": s["phi"],
           "dt": s["dt"], "factor": s["sizes_factor"], "dwell": s["sizes_dwell"], "sizes": []}
    path = part_files(args.out, "sizes")[0]
    old = load_part(args.out, "sizes") or {}
    if old and all(old.get(k) == out[k] for k in ("setting", "phi", "dt", "factor", "dwell")):
        out["sizes"] = [e for e in old.get("sizes", []) if e["L"] in s["sizes"]]
        out["dwell_checks"] = old.get("dwell_checks", [])
    t0 = time.time()
    done = {e["L"] for e in out["sizes"]}
    for L in s["sizes"]:
        if L in done:
            log_line(f"size L = {L}: kept from {path}")
            continue
        out["sizes"].append(_size_entry(args, s, L, s["sizes_dwell"], 1.8))
        out["sizes"].sort(key=lambda e: e["L"])
        write_part(args.out, "sizes", out)
    out.setdefault("dwell_checks", [])
    for L, dwell, above, *seed in s.get("sizes_dwell_checks", []):
        seed = int(seed[0]) if seed else 0
        if any(c["L"] == L and c["dwell"] == dwell and c.get("seed", 0) == seed
               for c in out["dwell_checks"]):
            log_line(f"size L = {L}, dwell {dwell:g}, seed {seed}: kept from {path}")
            continue
        out["dwell_checks"].append(_size_entry(args, s, L, dwell, above, seed))
        write_part(args.out, "sizes", out)
    return finish_part(args.out, "sizes", out, t0, _plot_sizes)


def _size_entry(args, s, L: float, dwell: float, above: float, seed: int = 0) -> dict:
    """One down ramp at box size L from ``above`` x the thesis's F_s = 0.148 / L (one seed)."""
    t1 = time.time()
    prepared = prepare(s, [seed], width=L)
    res, flips = down_ramp(args, s, prepared, above * THESIS["FsL_070"] / L,
                           s["sizes_factor"], dwell)
    b = flips[0]
    entry = {"L": L, "N": prepared[0].n, "phi": prepared[0].area_fraction, "dwell": dwell,
             "seed": seed, "start_over_thesis": above, "values": res.values, "fluid": res.fluid,
             "started_fluid": bool(np.all(np.asarray(res.fluid)[0])),
             "wall_s": time.time() - t1}
    if b is not None:
        entry.update(F_s=jsonable(b), FsL=b.value * L, FsL_error=b.error * L)
    log_line(f"size L = {L}, dwell {dwell:g}: {entry.get('FsL')}")
    return entry


def _plot_sizes(out) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 4))
    rows = [r for r in out["sizes"] if "FsL" in r]
    ax.errorbar([r["L"] for r in rows], [r["FsL"] for r in rows],
                [r["FsL_error"] for r in rows], fmt="o",
                label=f"F_s L (down ramp, dwell {out['dwell']:g})")
    for k, c in enumerate(out.get("dwell_checks", [])):
        if "FsL" in c:
            ax.errorbar([c["L"]], [c["FsL"]], [c["FsL_error"]], fmt="s", color=f"C{k + 1}",
                        label=f"L = {c['L']:g}, dwell {c['dwell']:g}"
                              + (f", seed {c['seed']}" if c.get("seed") else ""))
    ax.axhline(THESIS["FsL_070"], color="k", ls=":", label="thesis 0.148")
    ax.set(xlabel="L", ylabel="F_s L", title="Table 4.3 / Fig. 4.28")
    ax.legend()
    fig.tight_layout()
    return fig

