"""Pictures: snapshots drawn to scale in the thesis's colours (blue: has a bridge, red: no
bridge, maroon: immobilized), bridges as segments, optional velocity arrows."""

from __future__ import annotations

import numpy as np

BRIDGED = "#1f4fd8"
UNBRIDGED = "#d62728"
IMMOBILE = "#800000"


def disk_colors(state) -> list[str]:
    """One colour per disk, by the thesis's convention."""
    mobile = np.asarray(state.mobile)
    if state.bridges is None:
        has = np.zeros(mobile.shape, bool)
    else:
        has = np.asarray(state.bridges).any(axis=1)
    return [
        IMMOBILE if not m else (BRIDGED if h else UNBRIDGED)
        for m, h in zip(mobile, has, strict=True)
    ]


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


def draw(ax, scene, state, *, velocities: bool = False, title: str | None = None):
    """Draw one (unbatched) state on a matplotlib axis, to scale; positions are folded into the
    periodic box."""
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle

    pos = np.array(state.position, dtype=float)
    width = scene.boundary.width
    pos[:, 0] = np.mod(pos[:, 0], width)
    if not hasattr(scene.boundary, "top_wall"):
        pos[:, 1] = np.mod(pos[:, 1], scene.boundary.height)
    radius = np.asarray(state.radius)
    circles = [Circle((x, y), r) for (x, y), r in zip(pos, radius, strict=True)]
    ax.add_collection(
        PatchCollection(circles, facecolors=disk_colors(state), edgecolors="black", linewidths=0.3)
    )
    segs = bridge_segments(
        scene, state.replace(derivatives=state.derivatives.at[..., 0, :, :].set(pos))
    )
    if len(segs):
        ax.add_collection(LineCollection(segs, colors="#00bfff", linewidths=1.2))
    if velocities:
        v = np.asarray(state.velocity)
        ax.quiver(
            pos[:, 0],
            pos[:, 1],
            v[:, 0],
            v[:, 1],
            angles="xy",
            scale_units="xy",
            scale=2.0,
            width=0.003,
        )
    top = (
        scene.boundary.height
        if not hasattr(scene.boundary, "top_wall")
        else (scene.boundary.top_wall or float(pos[:, 1].max() + radius.max() + 0.5))
    )
    ax.set_xlim(0, width)
    ax.set_ylim(0 if hasattr(scene.boundary, "top_wall") else 0, top)
    ax.set_aspect("equal")
    if title:
        ax.set_title(title, fontsize=9)
    return ax
