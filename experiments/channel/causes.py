"""Part loop_causes: the measurements behind the loops' deviations from the thesis (Figs.
3.14-3.17). Why the gravity loop flows from g = 0.02-0.04 at 30 deg (the thesis: g_F = 0.1)
while the tilt loop at g = 0.1 holds to 35 deg (the thesis: theta_F = 30), and why V_x does not
follow eq. 3.19's 180 g sin(theta): each run starts from the sedimented pile and steps through
its legs (tilt, gravity, drag, duration), recording the pile's V_x, K, T_G and bridges."""

from __future__ import annotations

import math
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from reporting import RESULTS  # noqa: E402

import wetjax as wj  # noqa: E402
from wetjax.studies import channel as ch  # noqa: E402

from .analysis import bracket_deviation
from .common import (
    CHOSEN_MODEL,
    MODELS,
    PILE_TEXT,
    files,
    jsonable,
    log,
    model_pile,
    shown_command,
    stored_runs,
)

GAMMA_THESIS = 0.0044  # eq. 3.16: the thesis's friction coefficient per disk



def _direct(gravity, hold, model=None, dt_factor=1.0):
    """From the sediment straight to 30 deg at ``gravity``, held for ``hold``."""
    return dict(model=model, dt_factor=dt_factor, legs=[(30.0, gravity, 0.0, hold)])


def _runs(hold: float, step: float, drag_leg: float) -> dict:
    """The runs of a setting, by label: ``hold`` for a pile held at 30 deg, ``step`` per
    5-deg step of the stepped tilt, ``drag_leg`` per gravity of the drag control."""
    return {
        # the gravity loop's threshold without its low-g plateaus: the pile straight at 30 deg
        "direct_g0.02": _direct(0.02, 2 * hold),
        "direct_g0.04": _direct(0.04, hold),
        "direct_g0.1": _direct(0.1, hold),
        # what lowers it: the stiffness (chapter 2's A = 1e3) or the time step
        "direct_g0.04_A1e3": _direct(0.04, hold, model="spring_A1e3_specular"),
        "direct_g0.07_A1e3": _direct(0.07, hold, model="spring_A1e3_specular"),
        "direct_g0.1_A1e3": _direct(0.1, hold, model="spring_A1e3_specular"),
        "direct_g0.04_half_dt": _direct(0.04, hold, dt_factor=0.5),
        # the tilt loop's protocol at g = 0.1, stepped 0-25 deg by 5, then held at 30 deg
        "stepped_to_30deg": dict(model=None, dt_factor=1.0, legs=[
            (float(a), 0.1, 0.0, step) for a in range(0, 30, 5)] + [(30.0, 0.1, 0.0, hold)]),
        # the pile sedimented under the flow's own law (A = 1e4): no switch of the law at t = 0
        "model_pile_g0.04": dict(_direct(0.04, hold), pile="model"),
        "model_pile_g0.07": dict(_direct(0.07, hold), pile="model"),
        "model_pile_tilt_steps": dict(model=None, dt_factor=1.0, pile="model", stop_flowing=True,
                                      legs=[(float(a), 0.1, 0.0, 2 * step)
                                            for a in range(0, 65, 5)]),
        # eq. 3.14's friction made explicit: a drag b = 0.0044 per disk on the flowing channel
        "drag_control": dict(model=None, dt_factor=1.0, drag=True, legs=[
            (30.0, 0.1, 0.0, hold)] + [(30.0, g, GAMMA_THESIS, drag_leg)
                                       for g in (0.1, 0.05, 0.02)]),
    }


CAUSES_SETTINGS = {"quick": dict(runs=_runs(300.0, 50.0, 800.0), record=50.0, height=36.0),
                   "full": dict(runs=_runs(5000.0, 500.0, 2500.0), record=100.0, height=36.0),
                   "tiny": dict(runs=_runs(2.0, 0.5, 2.0), record=0.5, height=12.0,
                                dt_factor=0.5)}


def pile_record(state: wj.SimState) -> dict:
    """V_x (mean downhill velocity), K and T_G (kinetic energy about the mean flow) per
    mobile disk, and the bridges (all, to the floor) of one state."""
    mobile = np.asarray(state.mobile, bool)
    v = np.asarray(state.velocity)[mobile]
    m = np.asarray(state.mass)[mobile]
    census = ch.bridge_census(state)
    thermal = v - np.sum(m[:, None] * v, 0) / m.sum()
    return dict(t=float(state.time), V_x=float(np.mean(v[:, 0])),
                K=float(np.mean(0.5 * m * np.sum(v**2, 1))),
                T_G=float(np.mean(0.5 * m * np.sum(thermal**2, 1))),
                bridges=census.total, bridges_to_floor=census.to_floor)


def run_legs(model: str | None, spec: dict, settings: dict, pile) -> dict:
    """One run of ``spec``: the sedimented pile in the channel of height ``settings["height"]``
    under the model ``spec["model"]`` (default the chosen one), through its legs (tilt in deg,
    g, drag b, duration), a record every ``settings["record"]``; per leg whether the pile
    flows at its end (V_x > 0.05 in its last record, the loops' criterion without its error),
    and its V_x and T_G as the mean of its last (up to) three records. With ``stop_flowing``
    the run ends after the first leg that flows (an up leg of a loop)."""
    label = spec["model"] or model or CHOSEN_MODEL
    _, law, stiffness, wall, dt = {m[0]: m for m in MODELS}[label]
    dt *= spec["dt_factor"] * settings.get("dt_factor", 1.0)
    particles, prepared = pile
    channel = wj.Channel(prepared.width, top_wall=settings["height"], bottom_wall=True,
                         wall=wall)
    scene = ch.scene(channel, repulsion=law, drag=spec.get("drag", False))
    # guarded at g = 0.1, 30 deg, as the loops are (their low-g plateaus are not re-guarded)
    params = wj.Params(dt=dt, stiffness=stiffness, gravity=0.1, tilt=math.radians(30.0),
                       rupture_separation=0.01, drag=0.0)
    state = wj.initial_state(scene, particles, params)
    records, legs = [dict(pile_record(state), tilt_deg=None, gravity=None, drag=None)], []
    chunk = int(round(settings["record"] / dt))
    for k, (tilt_deg, gravity, drag, duration) in enumerate(spec["legs"]):
        params = params.replace(tilt=math.radians(tilt_deg), gravity=gravity, drag=drag)
        start = len(records)
        left = int(round(duration / dt))
        while left > 0:
            n = min(chunk, left)
            left -= n
            state = wj.run(scene, state, params, n).state
            records.append(dict(pile_record(state), tilt_deg=tilt_deg, gravity=gravity,
                                drag=drag, leg=k))
        last = records[max(start, len(records) - 3):]  # this leg's records only
        legs.append(dict(tilt_deg=tilt_deg, gravity=gravity, drag=drag, duration=duration,
                         flows=bool(records[-1]["V_x"] > 0.05),
                         V_x=float(np.mean([r["V_x"] for r in last])),
                         T_G=float(np.mean([r["T_G"] for r in last])),
                         bridges_to_floor=records[-1]["bridges_to_floor"]))
        if spec.get("stop_flowing") and legs[-1]["flows"]:
            break
    mobile = np.asarray(particles.mobile)
    mass = float(np.mean(np.pi * np.asarray(particles.radius)[mobile] ** 2))
    # the resting pile's kinetic energy one record after t = 0: what a switch of the contact
    # law leaves in it (the pile was at rest under its sedimentation law)
    return dict(model=label, law=law, stiffness=stiffness, wall=wall, dt=dt,
                mean_mass=mass, legs=legs, records=records,
                residual_kinetic_energy=records[1]["K"])


def causes_protocol(args) -> dict:
    """What part loop_causes' stored runs must share to be kept and extended."""
    return dict(setting=args.setting)


def part_loop_causes(args, s, pile) -> None:
    """The runs of :data:`CAUSES_SETTINGS`, each stored as it finishes (a run again keeps the
    stored ones)."""
    c = CAUSES_SETTINGS[args.setting]
    path = files("loop_causes")[0]
    protocol = causes_protocol(args)
    t0 = time.time()
    piles = {"stored": pile}
    for key, spec in c["runs"].items():
        runs = stored_runs(path, **protocol)
        if key in runs:
            log(f"loop_causes: {key} stored, kept")
            continue
        t1 = time.time()
        which = spec.get("pile", "stored")
        if which not in piles:  # sedimented under the model's own law
            piles[which] = model_pile(args.setting, args.model)
        r = run_legs(args.model, spec, c, piles[which])
        r.update(label=key, wall_s=time.time() - t1, pile=PILE_TEXT[which])
        log(f"loop_causes: {key}: " + ", ".join(
            f"{leg['tilt_deg']:g} deg g {leg['gravity']:g} b {leg['drag']:g}: "
            f"{'flows' if leg['flows'] else 'holds'} (V_x {leg['V_x']:.3g})"
            for leg in r["legs"]))
        runs = stored_runs(path, **protocol) | {key: r}
        out = dict(protocol, H=c["height"], record=c["record"],
                   command="python experiments/chapter3.py --parts loop_causes"
                   + (" --full" if args.full else ""),
                   wall_s=sum(x["wall_s"] for x in runs.values()),
                   runs=[runs[k] for k in c["runs"] if k in runs])
        RESULTS.write_json(path, out, default=jsonable)
        _plot(out)
        log("wrote", path, f"({time.time() - t0:.0f} s)")


def _plot(out: dict) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for r in out["runs"]:
        t = [x["t"] for x in r["records"]]
        ax = axes[1] if r["label"] == "drag_control" else axes[0]
        ax.plot(t, [x["V_x"] for x in r["records"]], label=r["label"])
    axes[0].set(xlabel="t [t0]", ylabel="V_x", yscale="symlog", title="the pile at 30 deg")
    drag = [r for r in out["runs"] if r["label"] == "drag_control"]
    axes[1].set(xlabel="t [t0]", ylabel="V_x", title=f"drag b = {GAMMA_THESIS} from t = "
                f"{drag[0]['legs'][0]['duration'] if drag else 0:g}")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.suptitle(f"loop causes, H = {out['H']:g} ({out['setting']})", fontsize=9)
    fig.tight_layout()
    RESULTS.save_figure(fig, files("loop_causes")[1], dpi=110)
    plt.close(fig)


def _leg_means(run: dict) -> list[dict]:
    """Each leg's V_x and T_G as the mean of its own last (up to) three records. The records
    carry their leg index; a run stored without it is split where the leg parameters change
    (consecutive legs of the runs here always differ in tilt, g or drag)."""
    if "records" not in run:
        return run["legs"]
    records = run["records"][1:]
    if records and "leg" in records[0]:
        index = [r["leg"] for r in records]
    else:
        index, k, previous = [], -1, None
        for r in records:
            key = (r["tilt_deg"], r["gravity"], r["drag"])
            k += key != previous
            previous = key
            index.append(k)
    out = []
    for k, leg in enumerate(run["legs"]):
        own = [r for r, i in zip(records, index, strict=True) if i == k][-3:]
        out.append(dict(leg, V_x=float(np.mean([r["V_x"] for r in own])),
                        T_G=float(np.mean([r["T_G"] for r in own]))))
    return out


def causes_summary(p: dict) -> dict:
    """The verdicts behind the loops' rows: the direct thresholds, the stiffness and step
    controls, the stepped tilt, and V_x under the drag against m g sin(theta) / b and eq.
    3.19's 180 g sin(theta)."""
    runs = {r["label"]: r for r in p["runs"]}
    out = {k: [dict(tilt_deg=leg["tilt_deg"], gravity=leg["gravity"], flows=leg["flows"],
                    V_x=leg["V_x"], bridges_to_floor=leg["bridges_to_floor"],
                    duration=leg["duration"])
               for leg in _leg_means(r)] for k, r in runs.items() if k != "drag_control"}
    # K one record after t = 0 (runs stored before the field existed carry it in records)
    out["residual_kinetic_energy"] = {
        k: r.get("residual_kinetic_energy", r["records"][1]["K"] if "records" in r else None)
        for k, r in runs.items()}
    if "drag_control" in runs:
        r = runs["drag_control"]
        out["drag_control"] = [dict(
            gravity=leg["gravity"], V_x=leg["V_x"], T_G=leg["T_G"],
            drag_limit=r["mean_mass"] * leg["gravity"] * math.sin(math.radians(leg["tilt_deg"]))
            / leg["drag"],
            eq_3_19=180.0 * leg["gravity"] * math.sin(math.radians(leg["tilt_deg"])))
            for leg in _leg_means(r) if leg["drag"] > 0]
    return out


def causes_rows(summary: dict, p: dict, gravity_fluidize=None) -> list[str]:
    """The results page's rows of part loop_causes; a row whose runs are missing is left out,
    and each verdict is read off the runs it names. ``gravity_fluidize``: the gravity loop's
    g_F bracket (midpoint, half width), which the pile straight from rest is compared with."""
    cmd = f"`{shown_command(p)}` ({p['setting']}, {p['wall_s'] / 60:.0f} min)"

    def flows(key):
        legs = summary.get(key)
        return None if not legs else legs[-1]["flows"]

    def verdict(key):
        legs = summary.get(key)
        if not legs:
            return None
        leg = legs[-1]
        return (f"{'flows' if leg['flows'] else 'holds'} (V_x {leg['V_x']:.2g}, bridges to the "
                f"floor: {leg['bridges_to_floor']})")

    def k_res_value(key):
        return summary.get("residual_kinetic_energy", {}).get(key)

    def k_res(key):
        value = k_res_value(key)
        return "-" if value is None else f"{value:.2g}"

    rows = []
    direct = [(k, verdict(k)) for k in ("direct_g0.02", "direct_g0.04", "direct_g0.1")]
    if all(v for _, v in direct):
        g = {k: float(k.split("_g")[1]) for k, _ in direct}
        held = [g[k] for k in g if flows(k) is False]
        flowed = [g[k] for k in g if flows(k)]
        low, high = max(held, default=0.0), min(flowed, default=math.inf)
        if not flowed:
            found = f"g_F > {low:g}: holds at every g run"
        elif held and low > high:
            found = "no single threshold over these g"
        else:
            found = f"g_F in {low:g}-{high:g}"
            if gravity_fluidize is not None:
                mid, half = gravity_fluidize
                overlap = low <= mid + half and mid - half <= high
                found += (f", overlapping the gravity loop's {mid - half:g}-{mid + half:g}: "
                          "its low-g plateaus are not the cause" if overlap else
                          f", apart from the gravity loop's {mid - half:g}-{mid + half:g}")
        rows.append("| why g_F is low: the pile straight from rest at 30 deg (no low-g plateaus) | "
                    "yields at g_F = 0.1 (section 3.5) | " + "; ".join(
                        f"g = {k.split('_g')[1]}: {v}" for k, v in direct) + " | "
                    + found + f" | {cmd} |")
    soft = [(k.split("_g")[1].split("_")[0], verdict(k)) for k in
            ("direct_g0.04_A1e3", "direct_g0.07_A1e3", "direct_g0.1_A1e3") if verdict(k)]
    baseline = flows("direct_g0.04")
    if soft and verdict("direct_g0.04_half_dt") and verdict("direct_g0.04_A1e3") and baseline:
        stiffness = ("the stiffness A = 1e4 lowers g_F" if flows("direct_g0.04_A1e3") is False
                     else "not the stiffness")
        step = ("dt / 2 changes nothing" if flows("direct_g0.04_half_dt")
                else "and so does the time step")
        rows.append("| why g_F is low: the same pile with chapter 2's A = 1e3 spring, and with "
                    "A = 1e4 at half the time step (A = 1e4 at its dt flows at g = 0.04) | g_F = "
                    "0.1 | A = 1e3: " + "; ".join(f"g = {g}: {v}" for g, v in soft)
                    + "; A = 1e4, dt / 2, g = 0.04: " + verdict("direct_g0.04_half_dt")
                    + f" | {stiffness}; {step} | {cmd} |")
    stepped = summary.get("stepped_to_30deg")
    if stepped:
        text, bracket = _steps(stepped)
        strengthened = not stepped[-1]["flows"] and flows("direct_g0.1")
        rows.append("| why theta_F is high: the stored pile's tilt at g = 0.1 stepped by 5 deg "
                    f"every t = {stepped[0].get('duration', 0):g} (the loop's steps without "
                    "their dwell) | theta_F = 30 | " + text + "; straight to 30 deg: "
                    + (verdict("direct_g0.1") or "-") + " | "
                    + ("the steps strengthen the pile" if strengthened else
                       "the steps alone do not strengthen the pile"
                       + ("" if bracket is None else "; " + _flip_text(bracket)))
                    + f" | {cmd} |")
    model = [(k, k.split("_g")[1], verdict(k)) for k in ("model_pile_g0.04", "model_pile_g0.07")
             if verdict(k)]
    if model:
        # like for like: the model pile at g = 0.04 against the stored pile at g = 0.04
        contrast = flows("model_pile_g0.04") is False and flows("direct_g0.04")
        quiet, shaken = k_res_value("model_pile_g0.04"), k_res_value("direct_g0.02")
        # 'left vibrating': the stored pile's residual motion 10x the model pile's
        vibrating = (quiet is not None and shaken is not None and quiet > 0
                     and shaken > 10 * quiet)
        rows.append("| why g_F is low: the pile sedimented under the flow's own law (A = 1e4), "
                    "straight to 30 deg | g_F = 0.1 | " + "; ".join(
                        f"g = {g}: {v}" for _, g, v in model)
                    + f"; K per disk at t = {p.get('record', 0):g} of a pile that holds: "
                    f"{k_res('model_pile_g0.04')} (g = 0.04; the stored pile at g = 0.02: "
                    f"{k_res('direct_g0.02')}) | "
                    + ("holds at g = 0.04, where the stored pile flows"
                       + (": the switch of the law at t = 0 leaves the pile vibrating (residual"
                          f" K x{shaken / quiet:.2g}) and lowers g_F" if vibrating else
                          "; the residual motion does not tell the piles apart")
                       if contrast else "no contrast with the stored pile at g = 0.04")
                    + f" | {cmd} |")
    steps = summary.get("model_pile_tilt_steps")
    if steps:
        text, bracket = _steps(steps)
        rows.append("| why theta_F is high: the pile sedimented under A = 1e4, its tilt at "
                    f"g = 0.1 stepped by 5 deg every t = {steps[0].get('duration', 0):g} | "
                    "theta_F = 30 | " + text + " | " + (_flip_text(bracket) or "-")
                    + f" | {cmd} |")
    if summary.get("drag_control"):
        d = summary["drag_control"]
        falls = all(a["V_x"] > b["V_x"] for a, b in zip(d, d[1:], strict=False))
        below = all(x["V_x"] < x["drag_limit"] for x in d)
        rows.append(f"| why V_x does not follow eq. 3.19: a uniform drag b = {GAMMA_THESIS} "
                    "(eq. 3.14's gamma) on the flowing channel, V_x at g = "
                    + ", ".join(f"{x['gravity']:g}" for x in d)
                    + " | 180 g sin(theta) = " + ", ".join(f"{x['eq_3_19']:.3g}" for x in d)
                    + " | " + ", ".join(f"{x['V_x']:.3g}" for x in d)
                    + " (m g sin(theta) / b: " + ", ".join(f"{x['drag_limit']:.3g}" for x in d)
                    + ") | " + ("V_x falls with g under a drag" if falls
                                else "V_x does not fall with g even under a drag")
                    + ("; below m g sin(theta) / b at every g: the drag carries only part of the "
                       "weight" if below else "") + f" | {cmd} |")
    return rows


def _flip_text(midpoint: float | None, thesis: float = 30.0, half: float = 2.5) -> str:
    """theta_F from a stepped tilt's flip (its midpoint, the steps' half width) against the
    thesis's value; "" when it never flipped."""
    if midpoint is None:
        return ""
    return (f"theta_F = {midpoint:.4g} +- {half:g} deg: "
            + bracket_deviation((midpoint, half), thesis, unit=" deg") + f" of {thesis:g}")


def _steps(legs: list[dict]) -> tuple[str, float | None]:
    """A stepped tilt's text (holds to, flows at) and the midpoint of its flip (None if it
    never flips after holding)."""
    flowed = [i for i, leg in enumerate(legs) if leg["flows"]]
    if not flowed:
        return f"holds to {legs[-1]['tilt_deg']:g} deg", None
    k = flowed[0]
    if k == 0:
        return f"flows at once ({legs[0]['tilt_deg']:g} deg)", None
    return (f"holds to {legs[k - 1]['tilt_deg']:g} deg, flows at {legs[k]['tilt_deg']:g} deg",
            0.5 * (legs[k - 1]["tilt_deg"] + legs[k]["tilt_deg"]))
