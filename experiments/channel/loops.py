"""Parts tilt_loop (Fig. 3.14), gravity_loop (Figs. 3.15-3.17) and bridges (Fig. 3.13) in the
chosen model at H = 36; their summaries and results rows."""

from __future__ import annotations

import json
import math
import os
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from reporting import RESULTS  # noqa: E402

import wetjax as wj  # noqa: E402
from wetjax.studies import channel as ch  # noqa: E402

from .analysis import (
    acf_decay,
    bracket_deviation,
    poisson_verdict,
    power_law,
    sigmas,
    weighted_line,
)
from .causes import causes_rows
from .common import PILE_TEXT, TILT, files, jsonable, log, model_pile, model_setup, shown_command
from .heterogeneity import bridges_rows

# parts tilt_loop (Fig. 3.14) and gravity_loop (Figs. 3.15-3.17) in the chosen model at H = 36
LOOP_SETTINGS = {"quick": dict(dwell=500.0, window=100.0, height=36.0),
                 "full": dict(dwell=5000.0, window=500.0, height=36.0),
                 "tiny": dict(dwell=2.0, window=1.0, height=12.0, dt_factor=0.5)}


LOOPS = {"tilt_loop": dict(field="tilt_deg", up=tuple(float(a) for a in range(0, 61, 5)),
                           down_step=5.0, fixed=dict(gravity=0.1)),
         "gravity_loop": dict(field="gravity", up=(0.0025, 0.005, 0.01, 0.02, 0.04, 0.08, 0.16,
                                                   0.32, 0.64),
                              down_step=None, fixed=dict(tilt=TILT))}
# the same loops in a pile sedimented under the model's own law (the stored pile settled at
# A = 1e3 and runs at the model's A, a switch that leaves it vibrating: part loop_causes)
LOOPS |= {f"{name}_model_pile": dict(spec, pile="model") for name, spec in list(LOOPS.items())}


def _loop_part(args, s, pile, part: str) -> None:
    """Fig. 3.14 (tilt at g = 0.1) or Figs. 3.15-3.17 (g at 30 deg): the control steps up from
    rest, one dwell per plateau, until the channel flows, then down until it is solid (or to
    zero). The gravity loop steps down by an eighth of the value it fluidized at. Per plateau:
    V_x and the books of its last window; the brackets of the two flips."""
    spec, lp = LOOPS[part], LOOP_SETTINGS[args.setting]
    label, _, _, _, scene, params = model_setup(args, lp, pile, **spec["fixed"])
    dt = params.dt
    if spec.get("pile") == "model":
        pile = model_pile(args.setting, label)
    t0 = time.time()
    particles, _ = pile
    up = spec["up"]

    # the wall time of a resumed loop adds the earlier runs' (kept beside the checkpoints)
    checkpoint = os.path.join(os.path.dirname(files(part)[0]), "checkpoints", f"channel_{part}.npz")
    clock = checkpoint.replace(".npz", ".wall_s.json")
    earlier = 0.0
    if os.path.exists(clock) and not RESULTS.force:
        with open(clock) as f:
            earlier = float(json.load(f)["wall_s"])

    def plateau(leg, k, partial):
        os.makedirs(os.path.dirname(clock), exist_ok=True)
        with open(clock, "w") as f:
            json.dump({"wall_s": earlier + time.time() - t0}, f)
        v = np.asarray(partial.averages[-1].mean["downhill_velocity"])[-1]
        log(f"{part}: {leg} plateau {k} {spec['field']} = {float(partial.values[-1]):g}: "
             f"fluid {bool(np.asarray(partial.fluid)[-1])}, V_x {float(v):.3g}")

    # a checkpoint per leg after every plateau (the full loops run for hours): run again, the
    # part resumes where it stopped; --force starts it over
    stored = [p for p in (checkpoint.replace(".npz", f".{leg}.npz") for leg in ("first", "back"))
              if os.path.exists(p)]
    if stored and RESULTS.force:
        for p in stored:
            os.remove(p)
        log(f"{part}: --force: started over (removed {', '.join(stored)})")
    elif stored:
        log(f"{part}: resuming from {', '.join(stored)}")
    res = ch.loop(scene, particles, params, spec["field"], up,
                  spec["down_step"], lp["dwell"], window_time=lp["window"], on_plateau=plateau,
                  down_fraction=None if spec["down_step"] else 1 / 8, checkpoint=checkpoint)
    mobile = np.asarray(particles.mobile)
    mass = float(np.sum(np.pi * np.asarray(particles.radius)[mobile] ** 2))

    def books(leg, values):
        """The last window's books per plateau: T_G, K and the rupture rate per disk, bridges
        per disk, the floor's share of the downhill weight (None where there is none)."""
        mean, error = res.plateau_means(leg)
        if not mean:
            return {}
        values = np.asarray(values, float)
        tilt = (np.radians(values) if spec["field"] == "tilt_deg"
                else np.full(len(values), params.tilt))
        gravity = values if spec["field"] == "gravity" else np.full(len(values), params.gravity)
        downhill = mass * gravity * np.sin(tilt)
        floor = -mean["floor_force"][:, 0] * pile[1].width
        return dict(T_G=mean["granular_temperature"], T_G_error=error["granular_temperature"],
                    kinetic_energy_per_disk=mean["kinetic_energy"] / mobile.sum(),
                    rupture_rate=mean["rupture_rate"], bridges_per_disk=mean["bridges_per_disk"],
                    floor_share=[None if w <= 0 else float(f / w)
                                 for f, w in zip(floor, downhill, strict=True)])

    out = dict(setting=args.setting, model=label, pile=PILE_TEXT[spec.get("pile", "stored")],
               field=spec["field"], dwell=lp["dwell"],
               window=lp["window"], H=lp["height"], dt=dt, S_c=0.01,
               command=f"python experiments/chapter3.py --parts {part}"
               + (" --full" if args.full else ""), wall_s=earlier + time.time() - t0,
               up=dict(values=res.up_values, fluid=res.up_fluid, V_x=res.up_velocity,
                       V_x_error=res.up_velocity_error, **books("up", res.up_values)),
               down=dict(values=res.down_values, fluid=res.down_fluid, V_x=res.down_velocity,
                         V_x_error=res.down_velocity_error,
                         **books("down", res.down_values)),
               fluidize=None if res.fluidize is None else list(res.fluidize),
               solidify=None if res.solidify is None else list(res.solidify), **spec["fixed"])
    RESULTS.write_json(files(part)[0], out, default=jsonable)
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    x_up = res.up_values if spec["field"] != "tilt_deg" else np.sin(np.radians(res.up_values))
    x_dn = (res.down_values if spec["field"] != "tilt_deg"
            else np.sin(np.radians(res.down_values)))
    ax.errorbar(x_up, res.up_velocity, res.up_velocity_error, marker="^", label="up")
    ax.errorbar(x_dn, res.down_velocity, res.down_velocity_error, marker="v", label="down")
    ax.set_xlabel("sin(theta)" if spec["field"] == "tilt_deg" else "g")
    ax.set_ylabel("V_x, last window [d / t0]")
    ax.set_title(f"{part} ({label}, H = {lp['height']:g}, dwell {lp['dwell']:g}, "
                 f"{args.setting})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    RESULTS.save_figure(fig, files(part)[1], dpi=110)
    plt.close(fig)
    log("wrote", files(part)[0])


# part bridges (Fig. 3.13): N_LB sampled every step of the chosen model's steady H = 36 flow
BRIDGE_SETTINGS = {"quick": dict(settle=2000.0, measure=100.0, height=36.0, max_lag=400),
                   "full": dict(settle=5000.0, measure=1000.0, height=36.0, max_lag=1000),
                   "tiny": dict(settle=1.0, measure=0.2, height=12.0, dt_factor=0.5,
                                max_lag=40)}


def part_bridges(args, s, pile) -> None:
    """Fig. 3.13: the chosen model at g = 0.1, H = 36, tilted at rest and run ``settle`` (the
    candidate's steady state: part models), then N_LB sampled at every step for ``measure``:
    its distribution against Poisson, its autocorrelation in steps of dt."""
    b = BRIDGE_SETTINGS[args.setting]
    label, _, _, _, scene, params = model_setup(args, b, pile)
    dt = params.dt
    t0 = time.time()
    particles, _ = pile
    state = wj.initial_state(scene, particles, params)
    state = wj.run(scene, state, params, int(round(b["settle"] / dt))).state
    log(f"bridges: settled to t = {float(state.time):g}")
    st = ch.bridge_statistics(scene, state, params, b["measure"], max_lag=b["max_lag"])
    out = dict(setting=args.setting, model=label, dt=dt, H=b["height"], g=0.1, S_c=0.01,
               settle=b["settle"], measure=b["measure"],
               command="python experiments/chapter3.py --parts bridges"
               + (" --full" if args.full else ""), wall_s=time.time() - t0, **st._asdict())
    RESULTS.write_json(files("bridges")[0], out, default=jsonable)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    keep = st.counts > 0
    k = st.values[keep]
    axes[0].bar(k, st.counts[keep], width=0.9, label="measured")
    poisson = np.exp(k * math.log(st.mean) - st.mean - np.array([math.lgamma(x + 1) for x in k]))
    axes[0].plot(k, poisson, "k.-", label=f"Poisson, mean {st.mean:.3g}")
    axes[0].set(xlabel="N_LB (bridges in the channel)", ylabel="fraction of samples")
    axes[0].legend(fontsize=8)
    axes[1].plot(np.arange(len(st.autocorrelation)), st.autocorrelation, "o-", ms=3)
    axes[1].axhline(math.exp(-1), color="0.5", lw=0.8, ls="--")
    axes[1].set(xlabel=f"lag [steps of dt = {dt:g}]", ylabel="autocorrelation of N_LB")
    fig.suptitle(f"Fig. 3.13: {label}, H = {b['height']:g}, g = 0.1, after t = {b['settle']:g}"
                 f", {st.samples} samples ({args.setting})", fontsize=9)
    fig.tight_layout()
    RESULTS.save_figure(fig, files("bridges")[1], dpi=110)
    plt.close(fig)
    log("wrote", files("bridges")[0])


def part_tilt_loop(args, s, pile) -> None:
    _loop_part(args, s, pile, "tilt_loop")


def part_gravity_loop(args, s, pile) -> None:
    _loop_part(args, s, pile, "gravity_loop")


def part_tilt_loop_model_pile(args, s: dict, pile) -> None:
    _loop_part(args, s, pile, "tilt_loop_model_pile")


def part_gravity_loop_model_pile(args, s: dict, pile) -> None:
    _loop_part(args, s, pile, "gravity_loop_model_pile")


def loop_summary(lp: dict, field: str) -> dict:
    """A loop part's brackets (midpoint and half width) and, over the fluid plateaus of the way
    down, V_x against sin(theta) (tilt: eq. 3.15's V_x = a (sin(theta) - s_0)) or against
    g sin(theta) (gravity: eq. 3.19's slope 180), each a weighted line with errors."""
    def bracket(b):
        return None if b is None else [0.5 * (b[0] + b[1]), 0.5 * abs(b[1] - b[0])]

    down = lp["down"]
    values = np.asarray(down["values"], float)
    fluid = np.asarray(down["fluid"], bool)
    v, e = np.asarray(down["V_x"], float), np.asarray(down["V_x_error"], float)
    # the tilt loop stores the tilt in degrees (its field), the gravity loop its fixed tilt
    # in radians (a Params field)
    x = (np.sin(np.radians(values)) if field == "tilt_deg"
         else values * math.sin(lp.get("tilt", TILT)))
    use = fluid & (e > 0)
    fit = weighted_line(x[use], v[use], e[use]) if use.sum() >= 2 else None
    # how V_x and T_G scale with the drive on the way down (loops that stored their books)
    scaling = {}
    for name, err in (("V_x", "V_x_error"), ("T_G", "T_G_error")):
        if name in down:
            y, ye = np.asarray(down[name], float), np.asarray(down[err], float)
            ok = use & (x > 0) & (y > 0) & (ye > 0)
            scaling[name] = power_law(x[ok], y[ok], ye[ok]) if ok.sum() >= 3 else None
    return dict(fluidize=bracket(lp["fluidize"]), solidify=bracket(lp["solidify"]),
                solidified=lp["solidify"] is not None, V_fit=fit, scaling=scaling,
                dwell=lp["dwell"],
                setting=lp["setting"], x="sin(theta)" if field == "tilt_deg" else "g sin(theta)")


def loops_table(out: dict, parts: dict) -> str:
    """The results page's rows of the tilt and gravity loops, from the summary."""
    rows = ["| claim | thesis | ours | deviation | command (setting, wall time) |",
            "|---|---|---|---|---|"]

    def cmd(part):
        p = parts[part]
        return (f"`{shown_command(p)}` ({p['setting']}, dwell {p['dwell']:g} per plateau, "
                f"{p['wall_s'] / 60:.0f} min)")

    def br(b, unit=""):
        return "not reached" if b is None else f"{b[0]:.4g} +- {b[1]:.2g}{unit} (bracket)"

    if "tilt_loop" in out:
        tl = out["tilt_loop"]
        for name, thesis, b in (("fluidizes (theta_F)", 30.0, tl["fluidize"]),
                                ("solidifies (theta_S)", 5.0, tl["solidify"])):
            dev = "-" if b is None else bracket_deviation(b, thesis, unit=" deg")
            rows.append(f"| tilt loop at g = 0.1, H = 36: {name} (Fig. 3.14) | {thesis:g} deg | "
                        f"{br(b, ' deg')} | {dev} | {cmd('tilt_loop')} |")
        fit = tl["V_fit"]
        text = ("fewer than two fluid plateaus on the way down" if fit is None else
                f"V_x = {fit['slope']:.3g} +- {fit['slope_error']:.2g} (sin(theta) "
                f"{'-' if fit['offset_H'] >= 0 else '+'} {abs(fit['offset_H']):.2g} +- "
                f"{fit['offset_H_error']:.2g}), {fit['points']} "
                f"plateaus, chi2/dof {fit['chi2_per_dof']:.2g}")
        dev = "-" if fit is None else sigmas(fit["slope"], fit["slope_error"], 18.0)
        rows.append("| V_x against sin(theta) on the way down (Fig. 3.14) | 18 (sin(theta) + "
                    f"0.0002) | {text} | slope {dev} | {cmd('tilt_loop')} |")
        rows += scaling_rows(tl, "tilt loop", "sin(theta)", "3.15",
                             cmd("tilt_loop"))
        g = out.get("gamma_drag")
        rows.append("| gamma = m g sin(theta) / V_x (eq. 3.15) | 0.0044 (eq. 3.16) | "
                    + ("-" if g is None else f"{g[0]:.3g} +- {g[1]:.2g}") + " | "
                    + ("-" if g is None else sigmas(g[0], g[1], 0.0044))
                    + f" | {cmd('tilt_loop')} |")
    if "gravity_loop" in out:
        gl = out["gravity_loop"]
        fit = gl["V_fit"]
        text = ("fewer than two fluid plateaus on the way down" if fit is None else
                f"slope {fit['slope']:.3g} +- {fit['slope_error']:.2g}, {fit['points']} "
                f"plateaus, chi2/dof {fit['chi2_per_dof']:.2g}")
        dev = "-" if fit is None else sigmas(fit["slope"], fit["slope_error"], 180.0)
        rows.append(f"| gravity loop at 30 deg: V_x against g sin(theta) on the way down (eq. "
                    f"3.19) | 180 g sin(theta) | {text} | {dev} | {cmd('gravity_loop')} |")
        rows += scaling_rows(gl, "gravity loop", "g sin(theta)", "3.19",
                             cmd("gravity_loop"))
        b = gl["fluidize"]
        dev = "-" if b is None else bracket_deviation(b, 0.1, "g_F")
        rows.append("| gravity loop: fluidizes at / solidifies on the way down (Figs. 3.15-3.17)"
                    f" | g_F = 0.1 (section 3.5); no solidification, free cooling toward g = 0 | "
                    f"fluid from {br(gl['fluidize'])}; "
                    + ("solid again at " + br(gl["solidify"]) if gl["solidified"]
                       else "fluid down to g = 0") + f" | {dev} | {cmd('gravity_loop')} |")
    if "bridges" in parts:
        bp = parts["bridges"]
        c = (f"`{shown_command(bp)}` ({bp['setting']}, settle t = {bp['settle']:g}, then "
             f"{bp['samples']} steps, {bp['wall_s'] / 60:.0f} min)")
        rows.append(f"| N_LB Poisson distributed (Fig. 3.13) | Poisson | mean {bp['mean']:.4g}, "
                    f"variance / mean {bp['fano']:.3g} (Poisson: 1), total-variation distance "
                    f"to Poisson {bp['poisson_distance']:.3g} | "
                    f"{poisson_verdict(bp['fano'], bp['samples'], bp['correlation_steps'])} "
                    f"| {c} |")
        steps, decay = bp["correlation_steps"], acf_decay(bp["autocorrelation"])
        measured = (f"below 1/e after {steps} +- 1 steps of dt = {bp['dt']:g}" if steps is not None
                    else "above 1/e over all measured lags")
        if decay is not None:
            measured += (f"; exponential fit over lags 1-{decay['lags']}: e-folding "
                         f"{decay['steps']:.3g} +- {decay['error']:.2g} steps"
                         + (" (extrapolated)" if decay["extrapolated"] else ""))
        ratio = (f"x{steps / 4:.2g} the thesis's ~4 steps" if steps is not None
                 else "beyond the measured lags, far above ~4 steps")
        if decay is not None:
            ratio += f" (e-folding x{decay['steps'] / 4:.2g})"
        rows.append("| autocorrelation of N_LB gone within ~4 steps of dt = 1e-4 (Fig. 3.13) | "
                    f"~4 steps | {measured} | {ratio} | {c} |")
    if "loop_causes" in out:
        rows += causes_rows(out["loop_causes"], parts["loop_causes"],
                            (out.get("gravity_loop") or {}).get("fluidize"))
    rows += model_pile_rows(out, parts, cmd, br)
    return "\n".join(rows + bridges_rows(out, parts))


def scaling_rows(summary: dict, loop: str, x: str, equation: str, command: str) -> list[str]:
    """The row of V_x's and T_G's power laws in the drive on a loop's way down. A linear drag
    (eq. 3.14) makes V_x proportional to the drive; a sink of a fixed energy per collision
    (f_LB S_c per rupture, a rupture per collision in a hot gas) makes the shear rate, so V_x,
    independent of it and T_G grow as its square (docs/results/chapter3.md)."""
    sc = summary.get("scaling") or {}
    v, t = sc.get("V_x"), sc.get("T_G")
    if v is None or t is None:
        return []
    return [f"| why V_x does not follow eq. {equation}: V_x and T_G against {x} on the {loop}'s "
            f"way down | V_x ~ ({x})^1 (eq. {equation}) | V_x ~ ({x})^({v['exponent']:.2f} "
            f"+- {v['exponent_error']:.2f}), T_G ~ ({x})^({t['exponent']:.2f} +- "
            f"{t['exponent_error']:.2f}), {v['points']} plateaus | V_x's exponent "
            f"{sigmas(v['exponent'], v['exponent_error'], 1.0)}; T_G's against the "
            f"fixed-energy-sink scaling 2: {sigmas(t['exponent'], t['exponent_error'], 2.0)}"
            f" | {command} |"]


def model_pile_rows(out: dict, parts: dict, cmd, br) -> list[str]:
    """The rows of the loops run in a pile sedimented under the model's own law: the why-rows
    of theta_F, theta_S and g_F (the stored pile's loops are the claims' rows)."""
    def dev(b, thesis, name, unit=""):
        return f"{name} not reached" if b is None else bracket_deviation(b, thesis, name, unit)

    rows = []
    if "tilt_loop_model_pile" in out:
        tl = out["tilt_loop_model_pile"]
        fit = tl["V_fit"]
        slope = ("" if fit is None else f"; V_x against sin(theta) on the way down: slope "
                 f"{fit['slope']:.3g} +- {fit['slope_error']:.2g} ({fit['points']} plateaus)")
        rows.append("| why theta_F is high: the tilt loop (g = 0.1, H = 36) in a pile sedimented "
                    "under the model's law | theta_F = 30, theta_S = 5 deg | fluid from "
                    f"{br(tl['fluidize'], ' deg')}; "
                    + (f"solid again at {br(tl['solidify'], ' deg')}" if tl["solidify"]
                       else "fluid down to 0 deg with a dwell of "
                       f"{parts['tilt_loop_model_pile']['dwell']:g} per plateau")
                    + f"{slope} | {dev(tl['fluidize'], 30.0, 'theta_F', ' deg')}; "
                    f"{dev(tl['solidify'], 5.0, 'theta_S', ' deg')} | "
                    f"{cmd('tilt_loop_model_pile')} |")
    if "gravity_loop_model_pile" in out:
        gl = out["gravity_loop_model_pile"]
        rows.append("| why g_F is low: the gravity loop (30 deg, H = 36) in a pile sedimented "
                    f"under the model's law | g_F = 0.1 | fluid from {br(gl['fluidize'])}; "
                    + ("solid again at " + br(gl["solidify"]) if gl["solidified"]
                       else "fluid down to g = 0")
                    + f" | {dev(gl['fluidize'], 0.1, 'g_F')} | {cmd('gravity_loop_model_pile')} |")
    return rows
