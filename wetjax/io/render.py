"""Pictures: snapshots drawn to scale in the thesis's colours (blue: has a bridge, red: no
bridge, maroon: immobilized), bridges as segments, optional velocity arrows."""

from __future__ import annotations

import numpy as np

from ..errors import InvalidInputError

BRIDGED = "#1f4fd8"
UNBRIDGED = "#d62728"
IMMOBILE = "#800000"


def _colors(mobile, bridged) -> list[str]:
    return [IMMOBILE if not m else (BRIDGED if h else UNBRIDGED)
            for m, h in zip(np.asarray(mobile, bool), np.asarray(bridged, bool), strict=True)]


def disk_colors(state) -> list[str]:
    """One colour per disk, by the thesis's convention."""
    mobile = np.asarray(state.mobile)
    has = np.zeros(mobile.shape, bool) if state.bridges is None else np.asarray(
        state.bridges).any(axis=1)
    return _colors(mobile, has)


def frame_height(boundary) -> float:
    """The height a picture of ``boundary`` shows: the box, the top wall, or the channel's cell."""
    if boundary.periodic_y:
        return boundary.height
    return boundary.top_wall or boundary.cell_box[1]


def bridge_segments(scene, state) -> np.ndarray:
    """(M, 2, 2) segments between bridged centres (minimum image, drawn from disk i)."""
    if state.bridges is None:
        return np.zeros((0, 2, 2))
    pos = np.asarray(state.position)
    idx = np.asarray(state.neighbors.idx)
    i, k = np.nonzero(np.asarray(state.bridges))
    j = idx[i, k]
    keep = i < j
    i, j = i[keep], j[keep]
    d = np.asarray(scene.boundary.displacement(pos[j], pos[i]))
    return np.stack([pos[i], pos[i] + d], axis=1)


def _folded(boundary, position) -> np.ndarray:
    """Positions folded into the periodic cell (x always; y in a periodic box)."""
    pos = np.array(position, dtype=float)
    pos[:, 0] = np.mod(pos[:, 0], boundary.width)
    if boundary.periodic_y:
        pos[:, 1] = np.mod(pos[:, 1], boundary.height)
    return pos


def periodic_images(boundary, position, radius):
    """(centres, radii, index of the disk) of every disk and of its periodic images that reach
    into the cell: a disk crossing an edge is drawn on both sides."""
    shifts = [(0.0, 0.0)]
    periodic_y = boundary.periodic_y
    for sx in (-1, 0, 1):
        for sy in ((-1, 0, 1) if periodic_y else (0,)):
            if (sx, sy) != (0, 0):
                shifts.append((sx * boundary.width, sy * (boundary.height if periodic_y else 0)))
    centres, radii, index = [], [], []
    top = frame_height(boundary)
    for dx, dy in shifts:
        c = position + np.array([dx, dy])
        inside = ((c[:, 0] + radius > 0) & (c[:, 0] - radius < boundary.width)
                  & (c[:, 1] + radius > 0) & (c[:, 1] - radius < top))
        if (dx, dy) == (0.0, 0.0):
            inside = np.ones(len(c), bool)
        centres.append(c[inside])
        radii.append(radius[inside])
        index.append(np.flatnonzero(inside))
    return np.concatenate(centres), np.concatenate(radii), np.concatenate(index)


def _picture(ax, boundary, pos, radius, colors, velocity, top, title):
    """Disks (with periodic images), velocity arrows scaled so that the fastest is one diameter
    long, axes in mean diameters, the title."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    centres, radii, index = periodic_images(boundary, pos, np.asarray(radius, float))
    ax.add_collection(PatchCollection(
        [Circle((x, y), r) for (x, y), r in zip(centres, radii, strict=True)],
        facecolors=[colors[k] for k in index], edgecolors="black", linewidths=0.3))
    if velocity is not None:
        v = np.asarray(velocity, float)
        fastest = float(np.max(np.hypot(v[:, 0], v[:, 1]))) if len(v) else 0.0
        ax.quiver(pos[:, 0], pos[:, 1], v[:, 0], v[:, 1], angles="xy", scale_units="xy",
                  scale=fastest if fastest > 0 else 1.0, width=0.003)
        title = f"{title or ''}{'; ' if title else ''}arrow of 1 d = speed {fastest:.3g} d/t0"
    wall = boundary.top_wall
    if wall is not None:  # the top wall as a thick line at H
        ax.axhline(wall, color="black", linewidth=2.0)
        top = max(top, wall + 0.3)
    _legend(ax, set(colors))
    ax.set_xlim(0, boundary.width)
    ax.set_ylim(0, top)
    ax.set_aspect("equal")
    ax.set_xlabel("x [d]", fontsize=8)
    ax.set_ylabel("y [d]", fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    return ax


LABELS = {BRIDGED: "mobile, bridged", UNBRIDGED: "mobile, no bridge", IMMOBILE: "immobile"}


def _legend(ax, present) -> None:
    """A small legend of the disk colours the picture uses."""
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=c, edgecolor="black", linewidth=0.3, label=label)
               for c, label in LABELS.items() if c in present]
    if handles:
        ax.legend(handles=handles, fontsize=6, loc="upper right", framealpha=0.8,
                  handlelength=1.0)


def draw(ax, scene, state, *, velocities: bool = False, title: str | None = None):
    """Draw one (unbatched) state on a matplotlib axis, to scale: positions folded into the
    periodic cell, disks crossing an edge drawn on both sides, bridges as segments; lengths in
    mean diameters d."""
    from matplotlib.collections import LineCollection

    boundary = scene.boundary
    pos = _folded(boundary, state.position)
    radius = np.asarray(state.radius)
    segs = bridge_segments(
        scene, state.replace(derivatives=state.derivatives.at[..., 0, :, :].set(pos))
    )
    top = (boundary.height if boundary.periodic_y
           else (boundary.top_wall or float(pos[:, 1].max() + radius.max() + 0.5)))
    _picture(ax, boundary, pos, radius, disk_colors(state),
             np.asarray(state.velocity) if velocities else None, top, title)
    if len(segs):
        ax.add_collection(LineCollection(segs, colors="#00bfff", linewidths=1.2))
    return ax


def draw_frame(ax, boundary, position, radius, mobile, bridges_per_disk, *, velocity=None,
               title: str | None = None, rupture_separation: float | None = None):
    """Draw a snapshot given as arrays (e.g. read back from H5MD or extended XYZ), with the
    thesis's colours and periodic images. The files keep each disk's bridge count, not the pair
    list: with ``rupture_separation`` (S_c) a segment joins two disks that both have bridges
    and lie within S_c of touching, which is every bridge and, rarely, a pair in reach that
    never touched (the hysteresis is not in the file)."""
    from matplotlib.collections import LineCollection

    pos = _folded(boundary, position)
    counts = np.asarray(bridges_per_disk)
    colors = _colors(mobile, counts > 0)
    _picture(ax, boundary, pos, radius, colors, velocity, frame_height(boundary), title)
    if rupture_separation is not None:
        segs = _likely_bridges(boundary, pos, np.asarray(radius, float), counts,
                               float(rupture_separation), np.asarray(mobile, bool))
        if len(segs):
            ax.add_collection(LineCollection(segs, colors="#00bfff", linewidths=1.2))
    return ax


def _likely_bridges(boundary, pos, radius, counts, reach, mobile,
                    limit: int = 4000) -> np.ndarray:
    """Segments between disks that both have bridges, at least one of them mobile, and whose
    gap is below ``reach`` (all pairs of the bridged disks; pictures of more than ``limit``
    bridged disks skip them)."""
    k = np.flatnonzero(counts > 0)
    if len(k) < 2 or len(k) > limit:
        return np.zeros((0, 2, 2))
    p, r = pos[k], radius[k]
    d = p[None, :, :] - p[:, None, :]
    d[..., 0] -= boundary.width * np.round(d[..., 0] / boundary.width)
    if boundary.periodic_y:
        d[..., 1] -= boundary.height * np.round(d[..., 1] / boundary.height)
    gap = np.hypot(d[..., 0], d[..., 1]) - r[:, None] - r[None, :]
    m = mobile[k]
    i, j = np.nonzero(np.triu((gap < reach) & (m[:, None] | m[None, :]), 1))
    return np.stack([p[i], p[i] + d[i, j]], axis=1)


def movie(path: str, boundary, frames: list[dict], *, fps: int = 10,
          velocities: bool = False) -> str:
    """Write a movie of ``frames`` (dicts with position, radius, mobile, bridges, time and
    optionally velocity, as :func:`wetjax.outputs.snapshot` makes them). ``.gif`` always works
    (Pillow); ``.mp4`` needs ffmpeg on the PATH and raises a clear error otherwise. Returns the
    path written."""
    import shutil

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    if not frames:
        raise ValueError("a movie needs at least one frame")
    if path.endswith(".mp4"):
        if shutil.which("ffmpeg") is None:
            raise RuntimeError("MP4 movies need ffmpeg on the PATH; write a .gif instead")
        writer = animation.FFMpegWriter(fps=fps)
    elif path.endswith(".gif"):
        writer = animation.PillowWriter(fps=fps)
    else:
        raise ValueError(f"movie format of {path!r} not supported: use .gif or .mp4")
    height = frame_height(boundary)
    fig, ax = plt.subplots(figsize=(6, 6 * height / boundary.width + 0.5))

    def show(k):
        ax.clear()
        f = frames[k]
        draw_frame(ax, boundary, f["position"], f["radius"], f["mobile"], f["bridges"],
                   velocity=f.get("velocity") if velocities else None,
                   title=f"t = {f['time']:.3g}")

    anim = animation.FuncAnimation(fig, show, frames=len(frames))
    anim.save(path, writer=writer)
    plt.close(fig)
    return path


PROFILES = ("profile_velocity", "profile_area_fraction", "profile_temperature",
            "profile_bridges", "profile_stress")
# what a profile's values are, in the thesis's units (section 1.2.4: length d = mean diameter,
# mass = disk area, force f_LB, time t0 = (m d / f_LB)^0.5)
VALUE_LABELS = {"profile_velocity": "drift velocity [d / t0]",
                "profile_area_fraction": "area fraction",
                "profile_temperature": "granular temperature T_G [f_LB d]",
                "profile_bridges": "bridges per disk",
                "profile_contacts": "contacts per disk",
                "profile_rupture_rate": "ruptures per disk [1 / t0]",
                "profile_shear_rate": "shear rate [1 / t0]",
                "profile_count": "disks per bin",
                "profile_stress": "stress [f_LB / d]"}


def value_label(name: str) -> str:
    """The axis label of a profile's values, with its unit."""
    return VALUE_LABELS.get(name, name.replace("profile_", "").replace("_", " "))


def profiles(path: str, records: dict, *, bin_size: float = 1.0, axis_label: str = "y",
             skip: int = 0, title: str | None = None) -> str:
    """One figure with every recorded profile (velocity, area fraction, temperature, bridges,
    stress), averaged over the records after the first ``skip``; a batch is averaged over
    replicas too. Bins are ``bin_size`` (one mean diameter) wide; the figure's title says over
    which times the average ran. Returns the path written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in PROFILES if n in records]
    if not names:
        raise InvalidInputError(f"no profiles recorded; record some of {PROFILES}")
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.4), squeeze=False)
    batched = np.ndim(records["time"]) == 2
    for ax, name in zip(axes[0], names, strict=True):
        value = np.asarray(records[name], float)
        value = value[:, skip:] if batched else value[skip:]
        mean = value.mean(axis=(0, 1) if batched else 0)
        coord = (np.arange(mean.shape[0]) + 0.5) * bin_size
        if mean.ndim == 1:
            ax.plot(mean, coord)
        else:
            flat = mean.reshape(mean.shape[0], -1)
            labels = {"profile_velocity": ["v_x", "v_y"],
                      "profile_area_fraction": ["all", "small", "large"],
                      "profile_stress": ["xx", "xy", "yx", "yy"]}.get(name)
            for c in range(flat.shape[1]):
                ax.plot(flat[:, c], coord, label=labels[c] if labels else str(c))
            ax.legend(fontsize=6)
        ax.set_title(name.replace("profile_", ""), fontsize=9)
        ax.set_xlabel(value_label(name), fontsize=8)
        ax.set_ylabel(f"{axis_label} [d]")
    time = np.asarray(records["time"], float)
    time = time[..., skip:]
    window = (f"averaged over t = {float(np.min(time)):.4g} .. {float(np.max(time)):.4g} "
              f"({time.shape[-1]} records)" if time.size else "no records")
    fig.suptitle(window if title is None else f"{title}: {window}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_COMPONENTS = {"profile_velocity": ["v_x", "v_y"],
               "profile_area_fraction": ["all", "small", "large"]}
_STRESS_PARTS = ("kinetic", "static")
_STRESS_SHOWN = (("xx", 0), ("xy", 1), ("yy", 3))  # S_yx = S_xy (central forces): not drawn


def _panels(averages: dict) -> list[tuple[str, str, list[tuple[str, int]] | None]]:
    """(profile name, panel title, [(label, component)] or None for all) per panel: the
    stress gets a kinetic and a static panel of xx, xy, yy, not eight series in one."""
    panels = []
    for name in (n for n in averages if n.startswith("profile_")):
        if name == "profile_stress":
            panels += [(name, f"{part} stress", [(f"S_{ab}", 4 * k + c) for ab, c in
                                                 _STRESS_SHOWN])
                       for k, part in enumerate(_STRESS_PARTS)]
        else:
            labels = _COMPONENTS.get(name)
            panels.append((name, name.replace("profile_", "").replace("_", " "),
                           list(zip(labels, range(len(labels)), strict=True)) if labels
                           else None))
    return panels


def averaged_profiles(path: str, averages: dict, *, window: int = -1, replica: int | None = None,
                      title: str | None = None) -> str:
    """One figure with every averaged profile of a run (``averages``: what
    :func:`wetjax.io.outputs.read_averages` returns) in window ``window`` (default the last),
    each point with its standard error from the block averages as an error bar; values
    labelled with their units, the stress as a kinetic and a static panel. Returns the path
    written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = _panels(averages)
    if not panels:
        raise InvalidInputError("the run averaged no profiles ([average] quantities profile_*)")
    columns = min(len(panels), 4)
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(max(3.4 * columns, 7.0), 3.3 * rows + 0.5),
                             squeeze=False)
    when = ""
    for ax, (name, heading, shown) in zip(axes.flat, panels, strict=False):
        entry = averages[name]
        mean, err = np.asarray(entry["mean"], float), np.asarray(entry["error"], float)
        mean, err = mean[window], err[window]
        if replica is not None and mean.ndim >= 2 and "bin_centers" in entry and \
                mean.shape[0] != len(entry["bin_centers"]):
            mean, err = mean[replica], err[replica]
        coord = np.asarray(entry.get("bin_centers", np.arange(mean.shape[0]) + 0.5), float)
        flat_m = mean.reshape(mean.shape[0], -1)
        flat_e = err.reshape(err.shape[0], -1)
        if shown is None:
            shown = [(None if flat_m.shape[1] == 1 else str(c), c)
                     for c in range(flat_m.shape[1])]
        for label, c in shown:
            ax.errorbar(coord, flat_m[:, c], yerr=flat_e[:, c], fmt="o-", ms=2.5, lw=0.8,
                        capsize=1.5, label=label)
        if len(shown) > 1:
            ax.legend(fontsize=6)
        ax.set_title(heading, fontsize=9)
        ax.set_xlabel(f"{entry.get('bin_axis', '')} [d]", fontsize=8)
        ax.set_ylabel(value_label(name), fontsize=8)
        t_end = float(np.asarray(entry["time"])[window])
        span = float(entry["window_steps"])
        when = f"window ending at t = {t_end:.4g} ({int(span)} steps, {entry['blocks']} blocks)"
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    head = "averaged profiles" if title is None else title
    fig.suptitle(f"{head}: {when}\nerror bars: standard error of the mean", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def color_counts(scene, state) -> dict:
    """How many disks of each colour a snapshot of ``state`` shows."""
    colors = disk_colors(state)
    return {"bridged": colors.count(BRIDGED), "unbridged": colors.count(UNBRIDGED),
            "immobile": colors.count(IMMOBILE)}
