"""Parts models (candidate laws, stiffnesses and walls at g = 0.1, H = 36) and books (does the
energy books' closure hold in a hot channel, per law, wall and dt); the candidates' table."""

from __future__ import annotations

import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from reporting import RESULTS  # noqa: E402

import wetjax as wj  # noqa: E402
from wetjax.studies import channel as ch  # noqa: E402

from .common import (
    MODEL_SETTINGS,
    MODELS,
    TILT,
    files,
    header,
    jsonable,
    log,
    model_verdict,
    run,
    stored_runs,
    write,
)
from .g1 import fmt


def part_models(args, s, pile) -> None:
    """Issue 40's candidate models at g = 0.1, H = 36, theta = 30 deg, one after another:
    the alpha = 0.5 spring at A = 1e3, 1e4, 1e5 (specular and soft top wall), Hertz and the
    hard-core Schulz law. Each finished candidate is stored at once; with ``--force`` stored
    candidates of the same protocol are kept and only the missing ones run, and
    ``--force --models LABELS`` reruns those labels (the others are kept)."""

    t0 = time.time()
    particles, prepared = pile
    m = MODEL_SETTINGS[args.setting]
    path = files("models")[0]
    stored = stored_runs(path, setting=args.setting)
    wanted = [c for c in MODELS if not args.models or c[0] in args.models.split(",")]
    runs = dict(stored)
    for label, law, stiffness, wall, dt in wanted:
        dt *= m.get("dt_factor", 1.0)  # the tiny pile's small disks need a shorter step
        if label in stored and not (args.force and args.models):
            log(f"models: {label} stored, kept (--force with --models {label} reruns it)")
            continue
        log(f"models: {label} ({law}, A = {stiffness:g}, {wall} wall, dt = {dt:g}, "
             f"t = {m['duration']:g})")
        r = run(particles, prepared.width, m["height"], wall, dict(s, window=m["window"]),
                 dt=dt, duration=m["duration"], gravity=m["gravity"], repulsion=law,
                 stiffness=stiffness)
        r["label"] = label
        r["verdict"] = model_verdict(r)
        runs[label] = r
        log(f"models: {label}: {r['verdict']}")
        # read-merge-write: candidates another process stored meanwhile are kept
        now = stored_runs(path, setting=args.setting)
        if now:
            runs = now | {k: v for k, v in runs.items() if k not in stored or k == label}
        out = header(args, "models", s, t0) | dict(
            duration=m["duration"], window=m["window"], g=m["gravity"], H=m["height"],
            runs=list(runs.values()))
        write("models", out, list(runs.values()),
               f"chapter 3 channel, candidate models at g = {m['gravity']:g}, H = "
               f"{m['height']:g} ({args.setting})")


# part books: (law, A, wall, dt) of a hot start; the energy books' closure per disk
BOOKS = (("nonlinear_spring", 1e4, "soft", 1e-4), ("nonlinear_spring", 1e4, "specular", 5e-5),
         ("nonlinear_spring", 1e4, "specular", 1e-4), ("nonlinear_spring", 1e4, "specular", 2e-4),
         ("hertz", 1e4, "specular", 1e-4), ("hertz", 1e4, "specular", 2e-4),
         ("nonlinear_spring", 1e3, "specular", 2e-4), ("nonlinear_spring", 1e3, "specular", 1e-4))


BOOKS_SETTINGS = {"quick": dict(duration=10.0, temperature=150.0, height=36.0),
                  "full": dict(duration=100.0, temperature=150.0, height=36.0),
                  "tiny": dict(duration=0.5, temperature=50.0, height=12.0)}


def part_books(args, s, pile) -> None:
    """Do the energy books close in a hot channel (thermal start at T_G = 150, the candidate
    models' T_G)? The gap rate per disk against the rupture dissipation it competes with, per
    law, wall and dt: a positive gap heats the flow with no physical source."""
    t0 = time.time()
    particles, prepared = pile
    b = BOOKS_SETTINGS[args.setting]
    hot = wj.configurations.thermal_velocities(particles, b["temperature"], seed=1)
    rows = []
    for law, stiffness, wall, dt in BOOKS:
        channel = wj.Channel(prepared.width, top_wall=b["height"], bottom_wall=True, wall=wall)
        params = wj.Params(dt=dt, gravity=0.1, tilt=TILT, rupture_separation=0.01,
                           stiffness=stiffness)
        c = ch.books_closure(ch.scene(channel, repulsion=law), hot, params, b["duration"])
        rows.append(dict(law=law, stiffness=stiffness, wall=wall, dt=dt, **c._asdict()))
        log(f"books: {law} A = {stiffness:g} {wall} dt = {dt:g}: gap {c.gap_rate:.4g} +- "
             f"{c.gap_error:.2g} per disk and unit time (dissipated {c.dissipated_rate:.4g})")
    out = dict(setting=args.setting, command="python experiments/chapter3.py --parts books"
               + (" --full" if args.full else ""), duration=b["duration"],
               temperature=b["temperature"], H=b["height"], g=0.1, theta_deg=30.0, S_c=0.01,
               wall_s=time.time() - t0, rows=rows)
    RESULTS.write_json(files("books")[0], out, default=jsonable)
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for (law, stiffness, wall), marker in zip(sorted({(r["law"], r["stiffness"], r["wall"])
                                                      for r in rows}), "osD^v", strict=False):
        sel = [r for r in rows if (r["law"], r["stiffness"], r["wall"]) == (law, stiffness, wall)]
        ax.errorbar([r["dt"] for r in sel], [r["gap_rate"] / r["dissipated_rate"] for r in sel],
                    [r["gap_error"] / r["dissipated_rate"] for r in sel], marker=marker,
                    capsize=3, label=f"{law} A = {stiffness:g}, {wall} wall")
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("time step dt")
    ax.set_ylabel("energy-book gap / rupture dissipation")
    ax.set_title(f"hot channel (T_G = {b['temperature']:g}, H = {b['height']:g}), t = "
                 f"{b['duration']:g} ({args.setting})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    RESULTS.save_figure(fig, files("books")[1], dpi=110)
    plt.close(fig)
    log("wrote", files("books")[0])


def models_table(mp: dict) -> str:
    """The results page's candidate-model rows (part models), verdicts from the JSON."""
    rows = [f"Candidate models at g = {mp['g']:g}, H = {mp['H']:g}, theta = 30 deg, t = "
            f"{mp['duration']:g} each (`python experiments/chapter3.py --parts models`, "
            f"{mp['setting']}); late = the last {mp['runs'][0]['late_windows']} windows of "
            f"{mp['window']:g}. Steady = K's drift within 2 sigma of 0, injected = dissipated "
            "within 2 sigma, K's drift over the second half within 2 sigma of 0 too (slope errors "
            "from the residuals, widened for correlated windows by the AR(1) factor), floor share "
            "within 0.1 of 1, no disk escaped (outside the channel at the end or for half a "
            "window; excursion = the largest share of a window a disk spent outside). Thesis at "
            "H = 36: "
            "V = 0.58 (36 - 13) = 13.3, T_G ~ 60.", "",
            "| model | dt | V = (2K/m)^0.5 | T_G | dK/dt per disk (late) | dK/dt per disk "
            "(second half) | injected - dissipated per disk | floor share | deep contacts | "
            "escaped (excursion) | steady | wall time |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    order = [m[0] for m in MODELS]
    for r in sorted(mp["runs"], key=lambda r: order.index(r["label"])
                    if r["label"] in order else 99):
        v, late = model_verdict(r), r["late"]
        rows.append(
            f"| {r['label']} | {r['dt']:g} | {fmt(v['V_from_K'])} | {fmt(v['T_G'])} | "
            f"{fmt(v['late_drift']['slope'])} +- {fmt(v['late_drift']['slope_error'])} | "
            f"{fmt(v['second_half_drift']['slope'])} +- "
            f"{fmt(v['second_half_drift']['slope_error'])} ({v['second_half_drift']['rise']:+.0%}"
            f" over it) | {fmt(late['injected_minus_dissipated'])} +- "
            f"{fmt(late['injected_minus_dissipated_error'])} | {fmt(late['floor_share'])} | "
            f"{fmt(late['deep_contact_fraction'])} | {v['escaped']} ({v['excursions']:.2g}) | "
            f"{'yes' if v['steady'] else 'no'} | {r['wall_s'] / 60:.0f} min |")
    return "\n".join(rows)
