"""The chapter-4 runs' shared ground: paths, the settings (``settings/<name>.toml``, checked
against ``SETTING_KINDS``), the result files (written through ``RESULTS``, refusing to replace
an earlier run's), logging, the prepared boxes and the down ramp the parts share. The output
folder is always passed in (``args.out``): nothing here is changed by ``main``."""

from __future__ import annotations

import functools
import json
import os
import time
import tomllib

import matplotlib.pyplot as plt
import numpy as np

import wetjax as wj
from wetjax import driven_box as box
from wetjax import protocols
from wetjax.io.results import OutputExistsError, ResultFiles

from .analysis import jsonable

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
FIGURES = os.path.join(ROOT, "figures")  # the default output folder (--out)
RESULTS = ResultFiles()  # main() sets --force
RESUMABLE = ("statics", "jump_dt", "viscosity")  # the parts --resume continues

SETTINGS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "settings")
SETTING_NAMES = ("quick", "tiny", "full")

# every key of a setting file, by kind: each file has all of them and no other
SETTING_KINDS = {
    "float": (
        "phi", "L", "dt", "prep_dt", "ensemble_duration", "ensemble_late", "window",
        "dry_duration", "dry_late", "loop_fluidize", "loop_fluidize_time", "loop_start",
        "loop_down_step", "loop_lowest", "loop_up_step", "loop_dwell", "loop_check_dwell",
        "jump_dwell", "thesis_ramp_dwell", "thesis_ramp_top", "jump_dt_dwell", "freeze_dwell",
        "freeze_dwell_jump_dwell", "thesis_n_dwell", "thesis_n_lowest", "energy_duration",
        "energy_from", "statics_L", "statics_growth", "vibration_time", "profiles_L",
        "profiles_duration", "profiles_window", "viscosity_L", "viscosity_duration",
        "viscosity_window", "locality_duration", "locality_window", "sizes_dwell",
        "sizes_factor", "rupture_dwell", "rupture_factor", "rupture_check_dwell",
        "rupture_check_start", "rupture_thesis_dwell", "phase_L", "phase_dwell", "phase_factor",
        "phase_wide_rupture"),
    "int": (
        "seeds", "dt_seeds", "dry_seeds", "loop_seeds", "fluidization_seeds", "step_plateaus",
        "step_seeds", "thesis_ramp_seeds", "freeze_dwell_seeds", "thesis_n_seeds",
        "thesis_n_more_seeds", "energy_seeds", "statics_seeds", "phase_up_plateaus"),
    "floats": (
        "ensemble_amplitudes", "dt_amplitudes", "dry_amplitudes", "dry_thesis_n_amplitudes",
        "dry_check_amplitudes", "dry_check_dampings", "dry_check_long", "jumps", "step_sizes",
        "jump_dt_amplitudes", "jump_dt_dts", "freeze_dwell_jumps", "energy_amplitudes",
        "statics_rupture_separations", "vibration_dts", "profiles_amplitudes",
        "viscosity_fractions", "viscosity_multiples", "locality_sizes", "locality_FL", "sizes",
        "rupture_separations", "phase_fractions"),
    "ints": ("dry_check_seeds",),
    "dwell_checks": ("sizes_dwell_checks",),  # [L, dwell, start over the thesis's F_s(, seed)]
}


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_floats(v) -> bool:
    return isinstance(v, list) and all(isinstance(x, float) for x in v)


KIND_CHECKS = {
    "float": (lambda v: isinstance(v, float), "a float (10.0, not 10)"),
    "int": (_is_int, "an integer"),
    "floats": (_is_floats, "an array of floats"),
    "ints": (lambda v: isinstance(v, list) and all(_is_int(x) for x in v),
             "an array of integers"),
    "dwell_checks": (lambda v: isinstance(v, list) and all(
        isinstance(r, list) and len(r) in (3, 4) and _is_floats(r[:3]) and all(
            _is_int(x) for x in r[3:]) for r in v),
        "an array of [L, dwell, start] (floats) or [L, dwell, start, seed] (seed an integer)"),
}


class SettingsError(ValueError):
    """A setting file that is not TOML, lacks a key, has one no part reads, or a value of the
    wrong kind."""


def check_setting(values: dict, where: str) -> dict:
    """``values`` if they have every key of ``SETTING_KINDS``, no other, each of its kind; else
    :class:`SettingsError` naming ``where`` and the keys."""
    kinds = {key: kind for kind, keys in SETTING_KINDS.items() for key in keys}
    unknown = [k for k in values if k not in kinds]
    if unknown:
        raise SettingsError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} (the "
                            "keys are SETTING_KINDS in experiments/isochoric/common.py)")
    missing = [k for k in kinds if k not in values]
    if missing:
        raise SettingsError(f"{where}: missing key(s) {', '.join(map(repr, missing))}")
    for key, value in values.items():
        ok, what = KIND_CHECKS[kinds[key]]
        if not ok(value):
            raise SettingsError(f"{where}: {key} must be {what}, not {value!r}")
    return values


def read_setting(path: str) -> dict:
    """A setting file, read and checked (:func:`check_setting`)."""
    where = os.path.relpath(path, ROOT)
    try:
        with open(path, "rb") as f:
            values = tomllib.load(f)
    except FileNotFoundError:
        raise SettingsError(f"{where}: no such setting file") from None
    except tomllib.TOMLDecodeError as err:
        raise SettingsError(f"{where}: not TOML ({err})") from None
    return check_setting(values, where)


@functools.cache
def load_setting(name: str) -> dict:
    """The setting ``name`` (quick, tiny or full) from ``settings/<name>.toml``."""
    if name not in SETTING_NAMES:
        raise SettingsError(f"no setting {name!r}; the settings are {', '.join(SETTING_NAMES)}")
    return read_setting(os.path.join(SETTINGS_DIR, f"{name}.toml"))


def setting_values(name) -> dict:
    """The setting a stored part names (its ``setting`` field), or {} for none or another."""
    return load_setting(name) if name in SETTING_NAMES else {}


def log_line(*args) -> None:
    print(time.strftime("%H:%M:%S"), *args, flush=True)


def pick_setting(args) -> tuple[str, dict]:
    name = "full" if args.full else ("tiny" if args.tiny else "quick")
    return name, load_setting(name)


def command(args, part: str) -> str:
    return "python experiments/chapter4.py --parts " + part + (" --full" if args.full else
                                                                "")


def write_part(folder: str, part: str, out: dict, fig=None) -> None:
    """A part's JSON (and its figure) into ``folder``."""
    path = RESULTS.write_json(part_files(folder, part)[0], out, default=jsonable)
    if fig is not None:
        RESULTS.save_figure(fig, part_files(folder, part)[1], dpi=110)
        plt.close(fig)
    log_line("wrote", path)


def part_files(folder: str, part: str) -> tuple[str, str]:
    return (os.path.join(folder, f"isochoric_{part}.json"),
            os.path.join(folder, f"isochoric_{part}.png"))


def finish_part(folder: str, part: str, out: dict, t0: float, plot) -> dict:
    """The last write of a part that wrote as it went: its wall time and its figure."""
    out["wall_s"] = time.time() - t0
    write_part(folder, part, out, plot(out))
    return out


def load_part(folder: str, part: str) -> dict | None:
    """A part's stored JSON in the output folder, or None."""
    path = part_files(folder, part)[0]
    return json.load(open(path)) if os.path.exists(path) else None


def resumable(part: str, args, width: float) -> dict | None:
    """The JSON of a stopped run of ``part`` at this setting and box size, to continue (its
    files become this run's); None when there is none."""
    path = part_files(args.out, part)[0]
    if not os.path.exists(path):
        return None
    earlier = json.load(open(path))
    if earlier.get("setting") != args.setting or float(earlier.get("L", -1)) != width:
        raise OutputExistsError(f"{path} is of another run (setting {earlier.get('setting')}, "
                                f"L = {earlier.get('L')}): --force to start again")
    RESULTS.regenerate(part_files(args.out, part))
    log_line(f"resuming {part}: {len(earlier.get('points', earlier.get('runs', [])))} entries kept")
    return earlier


def prepare(s: dict, seeds, *, width=None, phi=None, rupture_separation=0.01) -> list:
    out = []
    for seed in seeds:
        t0 = time.time()
        p = protocols.isochoric_box(phi or s["phi"], width or s["L"], seed=seed,
                                    dt=s["prep_dt"], rupture_separation=rupture_separation)
        log_line(f"prepared seed {seed}: N = {p.n}, phi = {p.area_fraction:.4f}, "
                 f"max overlap {p.max_overlap:.2g}, max speed {p.max_speed:.2g}, t = "
                 f"{float(p.state.time):g} ({time.time() - t0:.0f} s)")
        out.append(p)
    return out


def base_fields(s: dict, p) -> dict:
    return {"phi": p.area_fraction, "L": float(p.scene.boundary.width), "N": p.n, "dt": s["dt"],
            "prep_dt": s["prep_dt"]}


def scaled(prepared, scale: float, wet: bool = False):
    """A prepared box with every length multiplied by ``scale`` (mass ~ scale^2): the same
    packing with smaller disks in the thesis's L. Dry (``box.dry_scene``, no bridges) unless
    ``wet``: then Table 4.1's scene, with bridges between the disks in contact (S_c, f_LB and
    the spring's A are not scaled: they are the thesis's numbers)."""
    st = prepared.state
    width = float(prepared.scene.boundary.width) * scale
    scene = box_scene(width) if wet else box.dry_scene(width)
    particles = wj.Particles(np.asarray(st.position) * scale, np.asarray(st.radius) * scale,
                             np.asarray(st.species), np.asarray(st.mobile), None)
    params = prepared.params if wet else prepared.params.replace(capillary_force=0.0)
    state = wj.initial_state(scene, particles, params)
    state = state.replace(time=st.time)
    return prepared._replace(scene=scene, state=state, params=params)


def box_scene(width: float):
    """The scene of protocols.isochoric_box (Table 4.1), to read stored solids with."""
    return wj.Scene(wj.PeriodicBox(width), repulsion="nonlinear_spring", bridges="minimal",
                    drag=True, body_forces=("cosine_drive",))


# where each phase ramp starts (1.8x this guess of F_s L): Table 4.3's two points (0.148 at
# 0.70, 0.46 at 0.82) and rough guesses elsewhere; not a thesis curve; the viscosity part's
# amplitudes are multiples of it
def fs_guess(phi: float) -> float:
    return float(np.interp(phi, [0.525, 0.62, 0.70, 0.82, 0.84], [0.06, 0.105, 0.15, 0.42, 0.6]))



def down_ramp(args, s, prepared, start, factor, dwell, extra_params=None, plateaus=40):
    """F_s by a geometric ramp down from a fluid state (start may be per replica)."""
    scene = prepared[0].scene
    start = np.atleast_1d(np.asarray(start, float))
    state = wj.replicate(scene, [p.state for p in prepared])
    params = prepared[0].params.replace(dt=s["dt"], **(extra_params or {}))
    # fluidize at 1.5x the start, then step down
    state = wj.run(scene, state, params.replace(drive_amplitude=1.5 * start),
                   box.steps_for(100.0, s["dt"]), progress=args.progress).state
    average = box.box_average(s["dt"], dwell / 2)
    dwell_steps = box.steps_for(dwell, s["dt"], average.window)
    values = start[None, :] * factor ** np.arange(plateaus)[:, None]

    def log(k, partial):
        log_line(f"ramp down plateau {k}: F0 {np.asarray(partial.values[k]).round(6)} fluid "
                 f"{np.asarray(partial.fluid[k])}")

    res = box.ramp_until(scene, state, params, values, dwell_steps, average, fluid=False,
                         progress=args.progress, on_plateau=log)
    return res, box.first_flips(res, to_fluid=False, before=1.5 * start)

