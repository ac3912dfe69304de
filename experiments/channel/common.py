"""The chapter-3 runs' shared ground: settings, the candidate models, one flow run into a JSON
row (`run`), the drift verdicts, stored runs of a part, plotting and writing."""

from __future__ import annotations

import math
import os
import time
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from reporting import RESULTS  # noqa: E402

import wetjax as wj  # noqa: E402
from wetjax.studies import channel as ch  # noqa: E402

wj.enable_float64()

FIGURES = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                       "figures")


SETTINGS = {
    "quick": dict(duration=300.0, heights_duration=1000.0, dt=2e-4, heights=(18.0, 36.0),
                  window=10.0),
    "full": dict(duration=5000.0, heights_duration=5000.0, dt=1e-4,
                 heights=tuple(range(18, 41, 2)), window=50.0),
    "tiny": dict(duration=4.0, heights_duration=4.0, dt=2e-4, heights=(10.0, 14.0), window=1.0),
}


# part models: the candidate models of issue 40 at g = 0.1, H = 36, each at a dt the guard
# allows (label, repulsion law, A, top wall, dt); the quick setting runs them to t = 4000
MODELS = (("spring_A1e3_specular", "nonlinear_spring", 1e3, "specular", 2e-4),
          ("spring_A1e3_soft", "nonlinear_spring", 1e3, "soft", 2e-4),
          ("spring_A1e4_specular", "nonlinear_spring", 1e4, "specular", 1e-4),
          ("spring_A1e4_soft", "nonlinear_spring", 1e4, "soft", 1e-4),
          ("hertz_A1e4_specular", "hertz", 1e4, "specular", 2e-4),
          ("hertz_A1e5_specular", "hertz", 1e5, "specular", 2e-4),
          ("schulz_specular", "schulz", 1e3, "specular", 2e-4),
          ("spring_A1e5_specular", "nonlinear_spring", 1e5, "specular", 1e-5),
          # the chosen model at half its dt: does the step move the chapter's numbers?
          ("spring_A1e4_specular_dt5e-5", "nonlinear_spring", 1e4, "specular", 5e-5))


CHOSEN_MODEL = "spring_A1e4_specular"  # the candidate that passed every test (README)


MODEL_SETTINGS = {"quick": dict(duration=4000.0, window=50.0, height=36.0, gravity=0.1),
                  "full": dict(duration=10000.0, window=50.0, height=36.0, gravity=0.1),
                  "tiny": dict(duration=2.0, window=0.5, height=12.0, gravity=0.1,
                               dt_factor=0.5)}


THESIS = dict(V_slope=0.58, V_offset_H=13.0, ruptures_per_disk_to_steady=5000.0,
              V_at_36=0.58 * (36 - 13))


TILT, GRAVITY = math.radians(30.0), 1.0


def log(*args) -> None:
    print(time.strftime("%H:%M:%S"), *args, flush=True)


def files(part: str) -> tuple[str, str]:
    return (os.path.join(FIGURES, f"channel_{part}.json"),
            os.path.join(FIGURES, f"channel_{part}.png"))


# the loops' and part loop_causes' two piles
PILE_TEXT = {"stored": "Table 2.1 at A = 1e3 (dt 5e-4), run under the model's law",
             "model": "Table 2.1 under the model's own law (dt half the model's)"}


def model_pile(setting: str, label: str | None = None):
    """The seed-0 pile sedimented under model ``label``'s own law (default the chosen one) at
    half its time step (the guard's for the A = 1e4 spring at rest)."""
    _, _, stiffness, _, dt = {m[0]: m for m in MODELS}[label or CHOSEN_MODEL]
    factor = 0.5 if setting == "tiny" else 1.0  # the tiny pile's small disks, as model_setup
    log(f"preparing the pile under A = {stiffness:g} (Table 2.1, dt = {dt * factor / 2:g})")
    return pile(setting, stiffness=stiffness, dt=dt * factor / 2)


def pile(setting: str, stiffness: float = 1e3, dt: float = 5e-4):
    """The seed-0 pile of Table 2.1 (tiny: 40 disks, short stages), sedimented under the
    alpha = 0.5 spring at ``stiffness`` A with step ``dt``. The stored chapter-3 runs use the
    default A = 1e3 and run it under their model's law (A = 1e4 for the chosen one): part
    loop_causes measures what that switch does to a resting pile."""
    if setting == "tiny":
        return wj.protocols.sedimented_pile(40, width=9.0, seed=0, times=(2.0, 12.0, 16.0),
                                            stiffness=stiffness, dt=dt)
    return wj.protocols.sedimented_pile(200, width=18.0, seed=0, stiffness=stiffness, dt=dt)


def run(particles, width, height, wall, s, dt=None, damping=False, floor_depth=None,
         duration=None, ramp_time=0.0, gravity=GRAVITY, repulsion="nonlinear_spring",
         stiffness=1e3, extra=(), rupture_separation=0.01, start=None) -> dict:
    if floor_depth is not None:
        particles = ch.thicker_floor(particles, floor_depth)
    channel = wj.Channel(width, top_wall=height, bottom_wall=True, wall=wall)
    params = wj.Params(dt=dt or s["dt"], gravity=gravity, tilt=TILT,
                       rupture_separation=rupture_separation, stiffness=stiffness)
    f = ch.flow(ch.scene(channel, damping=damping, repulsion=repulsion), particles, params,
                duration or s["duration"], window_time=s["window"], ramp_time=ramp_time,
                extra=extra, start=start)
    mobile = np.asarray(particles.mobile)
    mass = float(np.mean(np.pi * np.asarray(particles.radius)[mobile] ** 2))
    ke = f.mean["kinetic_energy"]
    v = f.mean["downhill_velocity"]
    last = max(3, len(ke) // 5)
    verdict = wj.steady_states.drift_test(f.time[-last:], ke[-last:],
                                          f.error["kinetic_energy"][-last:])
    late = slice(-last, None)
    needed = ch.balance_needed(mass, gravity, TILT, float(np.mean(v[late])),
                               rupture_separation=rupture_separation)
    injected, dissipated = f.mean["power_injected"], f.mean["power_dissipated"]
    balance_error = float(np.hypot(np.std(injected[late], ddof=1),
                                   np.std(dissipated[late], ddof=1)) / np.sqrt(last))
    return dict(
        wall=wall, H=height, dt=params.dt, damping=damping, mean_mass=mass, ramp_time=ramp_time,
        floor=ch.floor(particles, width)._asdict(), floor_depth=floor_depth,
        time=f.time, downhill_velocity=v, kinetic_energy_per_disk=ke,
        granular_temperature=f.mean["granular_temperature"],
        power_injected_per_disk=f.mean["power_injected"],
        power_dissipated_per_disk=f.mean["power_dissipated"],
        rupture_rate=f.mean["rupture_rate"], floor_share=f.floor_share,
        acceleration_over_g_sin=f.acceleration, repulsion=repulsion, stiffness=stiffness,
        gravity=gravity, deep_contact_fraction=f.mean["deep_contact_fraction"],
        disks_outside=f.mean["disks_outside"],
        late_windows=last,
        late=dict(V_x=float(np.mean(v[late])),
                  kinetic_energy_per_disk=float(np.mean(ke[late])),
                  V_from_K=float(np.sqrt(2 * np.mean(ke[late]) / mass)),
                  floor_share=float(np.mean(f.floor_share[late])),
                  T_G=float(np.mean(f.mean["granular_temperature"][late])),
                  acceleration_over_g_sin=float(np.mean(f.acceleration[-(last - 1):])),
                  injected_over_dissipated=float(np.mean(f.mean["power_injected"][late])
                                                 / np.mean(f.mean["power_dissipated"][late])),
                  rupture_rate=float(np.mean(f.mean["rupture_rate"][late])),
                  injected_minus_dissipated=float(np.mean(injected[late] - dissipated[late])),
                  injected_minus_dissipated_error=balance_error,
                  deep_contact_fraction=float(np.nanmean(
                      f.mean["deep_contact_fraction"][late])),
                  rupture_rate_for_balance=float(needed)),
        kinetic_energy_slope=float(verdict.slope), kinetic_energy_slope_error=float(
            verdict.slope_error), kinetic_energy_steady=bool(verdict.steady),
        ruptures_per_disk=f.ruptures_per_disk, outside=f.outside, wall_s=f.wall_s,
        S_c=rupture_separation,
        **(_heterogeneity(f.mean["profile_area_fraction"], height, last)
           if "profile_area_fraction" in extra else {}),
        late_profiles={q: _late_mean(f.mean[q], last) for q in extra if q.startswith("profile")},
        **{name: _pressure(f.mean[q], last) for name, q in (
            ("pressure", "stress"), ("kinetic_pressure", "stress_kinetic"),
            ("static_pressure", "stress_static")) if q in extra})


def _pressure(stress_windows, last: int) -> dict:
    """P = (S_xx + S_yy) / 2 per window (eq. 3.5) and its late mean with its error; S_xx and
    S_yy late too (the thesis: S_xx = S_yy)."""
    s = np.asarray(stress_windows, float)
    p = 0.5 * (s[:, 0, 0] + s[:, 1, 1])
    return dict(windows=p, late=_late_mean(p, last), xx=_late_mean(s[:, 0, 0], last),
                yy=_late_mean(s[:, 1, 1], last), xy=_late_mean(s[:, 0, 1], last))


def _late_mean(windows, last: int) -> dict:
    """The mean of a quantity over the last ``last`` windows and its standard error (the
    scatter of the window means over sqrt(windows))."""
    w = np.asarray(windows, float)[-last:]
    return dict(mean=w.mean(0), error=w.std(0, ddof=1) / np.sqrt(len(w)))


def _heterogeneity(profiles, height: float, last: int) -> dict:
    """Eq. 3.6's Delta rho per window and of the late mean profile (the last ``last`` windows),
    with a jackknife error over those windows (the max and min of a noisy profile are biased
    up; the jackknife measures the scatter, the gas state's small value shows the bias)."""
    phi = np.asarray(profiles, float)
    phi = phi[..., 0] if phi.ndim == 3 else phi
    late = phi[-last:]
    whole = float(ch.heterogeneity(late.mean(0), height))
    leave_one_out = np.array([ch.heterogeneity(np.delete(late, k, 0).mean(0), height)
                              for k in range(len(late))])
    n = len(late)
    error = float(np.sqrt((n - 1) / n * np.sum((leave_one_out - leave_one_out.mean()) ** 2)))
    return dict(delta_rho=ch.heterogeneity(phi, height),
                late_delta_rho=dict(mean=whole, error=error, windows=n))


def label(r: dict) -> str:
    floor = f"_floor{r['floor_depth']:g}" if r.get("floor_depth") else ""
    return f"{r['wall']}{'_damped' if r['damping'] else ''}{floor}_dt{r['dt']:g}"


def jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x))


def _plot(runs: list[dict], title: str):
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for r in runs:
        name = r.get("label") or f"H={r['H']:g} " + label(r)
        axes[0].plot(r["time"], r["downhill_velocity"], label=name)
        axes[1].semilogy(r["time"], r["kinetic_energy_per_disk"], label=name)
        axes[2].semilogy(r["time"], np.asarray(r["power_injected_per_disk"])
                         / np.asarray(r["power_dissipated_per_disk"]), label=name)
    axes[0].set(xlabel="t", ylabel="<v_x>")
    axes[1].set(xlabel="t", ylabel="kinetic energy per disk")
    axes[2].set(xlabel="t", ylabel="injected / dissipated power")
    axes[2].axhline(1.0, color="k", lw=0.5)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def write(part: str, out: dict, runs: list[dict], title: str) -> None:
    RESULTS.write_json(files(part)[0], out, default=jsonable)
    fig = _plot(runs, title)
    RESULTS.save_figure(fig, files(part)[1], dpi=110)
    plt.close(fig)
    log("wrote", files(part)[0])


def shown_command(p: dict) -> str:
    """The command that regenerates a part's file ``p``: the full setting's files live under
    figures/full (files written before the commands said so lack the flags)."""
    base = p["command"].replace(" --full", "").replace(" --out figures/full", "")
    return base + (" --full --out figures/full" if p["setting"] == "full" else "")


def header(args, part: str, s: dict, t0: float) -> dict:
    return dict(setting=args.setting, command="python experiments/chapter3.py --parts " + part
                + (" --full" if args.full else ""), duration=s["duration"], dt=s["dt"],
                window=s["window"], theta_deg=30.0, g=GRAVITY, S_c=0.01, wall_s=time.time() - t0)


def _drift(r: dict, part: str) -> dict:
    """K per disk against t over the last fifth (``late``: the run's late windows) or the
    second half (``half``) of the run: least-squares slope, its standard error from the
    residuals widened for correlated windows (AR(1), :func:`wetjax.steady_states.drift_test`),
    and the relative rise over the span."""
    t = np.asarray(r["time"], float)
    k = np.asarray(r["kinetic_energy_per_disk"], float)
    # the run's start: 0 from rest, the prepared state's time for a continued flow
    origin = t[0] - (t[1] - t[0]) if len(t) > 1 else 0.0
    keep = ((t > origin + (t[-1] - origin) / 2) if part == "half"
            else (np.arange(len(t)) >= len(t) - r["late_windows"]))
    t, k = t[keep], k[keep]
    if len(t) < 3:  # a smoke run: too few windows to say
        return dict(slope=float("nan"), slope_error=float("nan"), windows=int(len(t)),
                    rise=float("nan"), steady=False)
    v = wj.steady_states.drift_test(t, k, np.zeros_like(k), correlated=True)
    return dict(slope=float(v.slope), slope_error=float(v.slope_error), windows=int(len(t)),
                rise=float(v.slope * (t[-1] - t[0]) / np.mean(k)), steady=bool(v.steady))


def model_verdict(r: dict) -> dict:
    """Is a candidate model's flow steady? K's drift over the late windows within 2 sigma of
    zero, injected = dissipated power within 2 sigma, the floor taking the downhill weight
    (share within 0.1 of 1) and no disk escaped: none outside at the end, none outside for
    half a window or more (a disk whose centre dips below the soft wall under the floor for a
    few samples and comes back is an excursion, reported as the largest window share)."""
    late = r["late"]
    balance = abs(late["injected_minus_dissipated"]) <= 2 * late[
        "injected_minus_dissipated_error"]
    floor = abs(late["floor_share"] - 1.0) <= 0.1
    escaped = max(int(r["outside"]), int(np.floor(max(r["disks_outside"]) + 0.5)))
    half, late_drift = _drift(r, "half"), _drift(r, "late")
    slow = half["steady"]
    return dict(kinetic_steady=late_drift["steady"], late_drift=late_drift, balance=bool(balance),
                floor=bool(floor), escaped=escaped,
                excursions=float(max(r["disks_outside"])), second_half_drift=half,
                second_half_steady=bool(slow),
                steady=bool(late_drift["steady"] and slow and balance and floor
                            and escaped == 0),
                V_from_K=late["V_from_K"], V_thesis=0.58 * (r["H"] - 13), T_G=late["T_G"],
                T_G_thesis=60.0)


def stored_runs(path: str, **protocol) -> dict:
    """The runs (by label) of a part's JSON at ``path`` written by the same protocol (its
    top-level ``protocol`` keys equal, e.g. setting and model); {} for none or another one.
    A file of the same protocol may then be rewritten without --force: the part writes it
    back with every stored run kept (another protocol's file is still refused). With --force
    an earlier run's file is ignored (the part starts over); this run's own file is read."""
    import json

    if not os.path.exists(path):
        return {}
    if RESULTS.force and os.path.abspath(path) not in RESULTS.written:
        return {}
    with open(path) as f:
        old = json.load(f)
    if any(old.get(k) != v for k, v in protocol.items()):
        return {}
    RESULTS.regenerate(path, path[:-len(".json")] + ".png")
    return {r["label"]: r for r in old["runs"]}


def stratification(profiles, height: float, margin: float = 2.0) -> np.ndarray:
    """The plug's sign: the mean area fraction of the bulk's top third minus its bottom third
    (positive: dense on top of dilute, the Leidenfrost ordering), per profile."""
    phi = np.asarray(profiles, float)
    phi = phi[..., 0] if phi.ndim == 3 else phi
    y = np.arange(phi.shape[-1]) + 0.5
    lo, hi = margin, height - margin
    third = (hi - lo) / 3
    top, bottom = (y > hi - third) & (y < hi), (y > lo) & (y < lo + third)
    return np.nanmean(phi[..., top], -1) - np.nanmean(phi[..., bottom], -1)


class Setup(NamedTuple):
    """A part's channel in one candidate model: its label and laws, the scene and parameters."""

    label: str
    law: str
    stiffness: float
    wall: str
    scene: object
    params: object


def model_setup(args, settings: dict, pile, **params) -> Setup:
    """The candidate ``--model`` names (default ``CHOSEN_MODEL``) in the part's channel of
    height ``settings["height"]`` on the pile's floor: theta = 30 deg, g = 0.1, S_c = 0.01
    unless ``params`` say otherwise; dt the candidate's, times ``settings["dt_factor"]`` (the
    tiny pile's small disks need a shorter step)."""
    label = args.model or CHOSEN_MODEL
    _, law, stiffness, wall, dt = {m[0]: m for m in MODELS}[label]
    channel = wj.Channel(pile[1].width, top_wall=settings["height"], bottom_wall=True,
                         wall=wall)
    values = dict(tilt=TILT, gravity=0.1, rupture_separation=0.01) | params
    return Setup(label, law, stiffness, wall, ch.scene(channel, repulsion=law),
                 wj.Params(dt=dt * settings.get("dt_factor", 1.0), stiffness=stiffness,
                           **values))
