"""Parts walls, heights, tilt_ramp, damped: the channel at g = 1 (the captions' gravity), where
the model as written has no steady flow; and their results table."""

from __future__ import annotations

import time

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402

import wetjax as wj  # noqa: E402

from .common import header, label, log, run, shown_command, write


def part_walls(args, s, pile) -> None:
    t0 = time.time()
    particles, prepared = pile
    height = s["heights"][-1]
    runs = []
    # (wall, dt, eq. 4.3 damping, floor depth): the thesis's wall read three ways, then
    # controls: viscous damping, a two-layer floor, half the time step
    for wall, dt, damping, depth in (("soft", None, False, None), ("specular", None, False, None),
                                     ("bounce_back", None, False, None),
                                     ("soft", None, True, None), ("soft", None, False, 0.9),
                                     ("soft", s["dt"] / 2, False, None)):
        log(f"walls: {wall} H={height} dt={dt or s['dt']} damping={damping} floor={depth}")
        runs.append(run(particles, prepared.width, height, wall, s, dt=dt, damping=damping,
                         floor_depth=depth))
    out = header(args, "walls", s, t0) | dict(H=height, runs=runs)
    write("walls", out, runs, f"chapter 3 channel, H = {height:g}: top walls ({args.setting})")


def part_heights(args, s, pile) -> None:
    t0 = time.time()
    particles, prepared = pile
    runs = []
    for height in s["heights"]:
        log(f"heights: bounce_back H={height}")
        runs.append(run(particles, prepared.width, height, "bounce_back", s,
                         duration=s["heights_duration"]))
    out = header(args, "heights", s, t0) | dict(runs=runs, duration=s["heights_duration"])
    write("heights", out, runs, f"chapter 3 channel, bounce-back wall ({args.setting})")


def fmt(x: float) -> str:
    return f"{x:.3g}"


def _accel(r) -> float:
    return r["late"]["acceleration_over_g_sin"]


def _kinetic(r) -> str:
    trend = "steady" if r["kinetic_energy_steady"] else (
        "rising" if r["kinetic_energy_slope"] > 0 else "falling")
    return (f"K per disk {fmt(r['late']['kinetic_energy_per_disk'])} ({trend}: "
            f"{fmt(r['kinetic_energy_slope'])} +- {fmt(r['kinetic_energy_slope_error'])} "
            f"per unit time over the last {r['late_windows']} windows)")


def _command(p: dict) -> str:
    return (f"`{shown_command(p)}` ({p['setting']}, t = {p['duration']:g} per run, "
            f"{p['wall_s'] / 60:.0f} min)")


def _walls_rows(walls: dict, cmd_w: str) -> list[str]:
    """Part walls: the free top walls (and controls), then the bounce-back wall."""
    free = [r for k, r in walls.items() if not k.startswith("bounce_back")]
    first = "; ".join(
        f"{label(r)}: <v_x> {fmt(r['late']['V_x'])}, d<v_x>/dt = {fmt(_accel(r))} g "
        f"sin(theta), floor share {fmt(r['late']['floor_share'])}" for r in free)
    slowest = min(_accel(r) for r in free)
    verdict1 = (f"no steady state: every run still accelerates at >= {fmt(slowest)} g "
                "sin(theta)" if slowest > 0.05 else
                f"the slowest run accelerates at {fmt(slowest)} g sin(theta) only")
    bb = [r for k, r in walls.items() if k.startswith("bounce_back")]
    bb_text = "; ".join(f"H = {r['H']:g}: <v_x> {fmt(r['late']['V_x'])}, d<v_x>/dt = "
                        f"{fmt(_accel(r))} g sin(theta), {_kinetic(r)}" for r in bb)
    momentum = all(abs(_accel(r)) < 0.05 for r in bb)
    energy = all(r["kinetic_energy_steady"] for r in bb)
    verdict2 = (f"downhill momentum {'closes' if momentum else 'does not close'} "
                f"(abs(d<v_x>/dt) {'<' if momentum else '>='} 0.05 g sin(theta)); kinetic energy "
                f"{'steady' if energy else 'not steady'}")
    return [
        f"| tilted at 30 deg, N = 200 flows to a steady state (soft or specular top wall, "
        f"controls) | steady after ~5000 ruptures per disk (Fig. 3.1) | {first} | {verdict1} | "
        f"{cmd_w} |",
        f"| the same with a bounce-back top wall (v -> -v) | (\"reflective\") | {bb_text} | "
        f"{verdict2} | {cmd_w} |"]


def _heights_rows(heights: list, fit: dict, cmd_h: str) -> list[str]:
    """Part heights: steadiness, V(H) and the power books at each height."""
    steady = "; ".join(f"H = {r['H']:g}: {_kinetic(r)}, {fmt(r['ruptures_per_disk'])} ruptures "
                       "per disk" for r in heights)
    n_steady = sum(r["kinetic_energy_steady"] for r in heights)
    vk = ", ".join(f"{fmt(r['late']['V_from_K'])} (H = {r['H']:g}; thesis "
                   f"{fmt(0.58 * (r['H'] - 13))})" for r in heights)
    v_fit = (f"fit over {fit['V_fit_points']} steady heights: V = {fmt(fit['V_slope'])} "
             f"(H - {fmt(fit['V_offset_H'])})" if fit.get("V_slope") is not None else
             f"not fitted: {fit.get('V_fit_reason')}")
    books = ", ".join(f"{fmt(r['late']['injected_over_dissipated'])} (H = {r['H']:g}; "
                      f"f_R/N {fmt(r['late']['rupture_rate'])} against "
                      f"{fmt(r['late']['rupture_rate_for_balance'])} needed)" for r in heights)
    balance = [_balance(r) for r in heights]
    beyond = [f"{'more' if q > 1 else 'less'} injected than dissipated at H = {r['H']:g} "
              f"({(q - 1) / e:+.1f} sigma)" for r, (q, e) in zip(heights, balance, strict=True)
              if np.isfinite(e) and e > 0 and abs(q - 1) > 2 * e]
    return [
        f"| steady kinetic energy, bounce-back wall | steady after ~5000 ruptures per disk "
        f"(Fig. 3.1) | {steady} | {n_steady} of {len(heights)} heights steady | {cmd_h} |",
        f"| V = (2K/m)^0.5 = 0.58 (H - 13) (eqs. 3.2-3.3) | 0.58 (H - 13) | late V {vk} | "
        f"{v_fit} | {cmd_h} |",
        f"| injected = dissipated power (App. B) | balance | injected/dissipated {books} | "
        + ("; ".join(beyond) if beyond else "balanced within 2 sigma at every height")
        + " (error: the late windows' scatter of the ratio, AR(1)-widened)" + f" | {cmd_h} |"]


def _balance(run: dict) -> tuple[float, float]:
    """Injected over dissipated power over the late windows, and its standard error from the
    windows' scatter of the ratio, widened by their lag-1 autocorrelation (NaN from one
    window)."""
    n = run["late_windows"]
    inj = np.asarray(run["power_injected_per_disk"][-n:])
    dis = np.asarray(run["power_dissipated_per_disk"][-n:])
    ratio = inj / dis
    # neighbouring windows are correlated: widen by the AR(1) factor, as the models rows do
    inflation = float(wj.steady_states.ar1_inflation(ratio))
    return (float(inj.mean() / dis.mean()),
            float(ratio.std(ddof=1) / np.sqrt(n) * inflation) if n > 1 else float("nan"))


def _tilt_ramp_row(tp: dict, walls: dict) -> str:
    """Part tilt_ramp against the walls part's soft wall tilted at once."""
    r = tp["runs"][0]
    cmd_t = f"`{shown_command(tp)}` ({tp['setting']}, ramp t = {tp['ramp_time']:g} then " \
            f"t = {tp['duration']:g}, {tp['wall_s'] / 60:.0f} min)"
    sudden = walls.get(f"soft_dt{r['dt']:g}")
    compare = (f"; tilted at once: {fmt(_accel(sudden))} g sin(theta)" if sudden else "")
    return (f"| the tilt protocol: 30 deg reached in 10 steps over t = "
            f"{tp['ramp_time']:g} (soft wall, H = {r['H']:g}) | tilt after Table 2.1 "
            f"| <v_x> {fmt(r['late']['V_x'])}, d<v_x>/dt = {fmt(_accel(r))} g "
            f"sin(theta), floor share {fmt(r['late']['floor_share'])}{compare} | "
            f"{'runs away as well' if _accel(r) > 0.05 else 'no runaway'} | {cmd_t} |")


def _damped_row(dp: dict, fit: dict) -> str:
    """Part damped: V(H) and T_G with eq. 4.3's damping (fitted where every height is
    steady)."""
    runs = dp["runs"]
    text = "; ".join(f"H = {r['H']:g}: <v_x> {fmt(r['late']['V_x'])}, V = (2K/m)^0.5 "
                     f"{fmt(r['late']['V_from_K'])}, T_G "
                     f"{fmt(np.mean(r['granular_temperature'][-r['late_windows']:]))}"
                     f", {_kinetic(r)}, injected/dissipated "
                     f"{fmt(r['late']['injected_over_dissipated'])}" for r in runs)
    fitd = fit.get("damped_V_fit")
    verdict = (f"V = {fmt(fitd['slope'])} +- {fmt(fitd['slope_error'])} (H - "
               f"{fmt(fitd['offset_H'])} +- {fmt(fitd['offset_H_error'])}), "
               f"{fitd['points']} points (thesis 0.58 (H - 13))" if fitd else
               f"{sum(r['kinetic_energy_steady'] for r in runs)} of {len(runs)} heights "
               "steady: no fit")
    return (f"| control off the thesis's model: bounce-back wall + eq. 4.3 damping | "
            f"V = 0.58 (H - 13), T_G ~ 60 at H = 36 | {text} | {verdict} | {_command(dp)} |")


def table(parts: dict, fit: dict) -> str:
    """The results page's chapter-3 rows, from the parts' JSON; every verdict is computed."""
    walls = {label(r): r for r in parts["walls"]["runs"]}
    rows = [
        "| claim | thesis | ours | deviation | command (setting, wall time, one core) |",
        "|---|---|---|---|---|",
        *_walls_rows(walls, _command(parts["walls"])),
        *_heights_rows(parts["heights"]["runs"], fit, _command(parts["heights"])),
    ]
    if "tilt_ramp" in parts:
        rows.append(_tilt_ramp_row(parts["tilt_ramp"], walls))
    if "damped" in parts:
        rows.append(_damped_row(parts["damped"], fit))
    return "\n".join(rows)


def part_tilt_ramp(args, s, pile) -> None:
    """The tilt protocol as a suspect: the soft wall at the largest H with the tilt stepped up
    to 30 deg in 10 plateaus over t = 100 before the averaged run (the walls part tilts at
    once)."""
    t0 = time.time()
    particles, prepared = pile
    height = s["heights"][-1]
    ramp = 100.0 if args.setting != "tiny" else 1.0
    log(f"tilt_ramp: soft H={height}, ramp over t = {ramp:g}")
    runs = [run(particles, prepared.width, height, "soft", s, ramp_time=ramp)]
    out = header(args, "tilt_ramp", s, t0) | dict(runs=runs, ramp_time=ramp)
    write("tilt_ramp", out, runs, f"chapter 3 channel, tilt ramped over t = {ramp:g} "
           f"({args.setting})")


def part_damped(args, s, pile) -> None:
    """A control off the thesis's model: the bounce-back wall with eq. 4.3's viscous damping in
    every contact, at three heights (does a sink in every collision give a steady V(H)?)."""
    t0 = time.time()
    particles, prepared = pile
    runs = []
    heights = (s["heights"][0], 0.5 * (s["heights"][0] + s["heights"][-1]), s["heights"][-1])
    for height in heights:
        log(f"damped: bounce_back H={height}")
        runs.append(run(particles, prepared.width, height, "bounce_back", s, damping=True))
    out = header(args, "damped", s, t0) | dict(runs=runs)
    write("damped", out, runs, f"chapter 3 channel, bounce-back wall + eq. 4.3 damping "
           f"({args.setting})")
