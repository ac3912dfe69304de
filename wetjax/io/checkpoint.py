"""Checkpoints: the full state (Gear derivatives, bridge mask, neighbour list, counters) written
atomically, and read back into a state that continues bit-identically.

Format: one ``.npz`` (numpy's zip of arrays) holding every array leaf of the state by its pytree
path plus the static neighbour-list sizes. It is written to a temporary file in the same folder,
flushed and fsynced, then renamed over the old checkpoint, so a run killed mid-write leaves the
previous checkpoint intact. (orbax, which jax-md brings, would also work; a flat npz needs no
async machinery, is readable from any numpy, and round-trips the static fields we must restore.)
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import dataclasses

from ..errors import WetjaxError
from ..sim import neighbors
from ..sim.state import Books, SimState

FORMAT_VERSION = 1


def _leaves_with_paths(state):
    flat, treedef = jax.tree_util.tree_flatten_with_path(state)
    return [(jax.tree_util.keystr(path), leaf) for path, leaf in flat], treedef


def pack(state: SimState, metadata: dict | None = None) -> dict:
    """The state as a flat dict of numpy arrays (every leaf by its pytree path, plus the static
    neighbour-list sizes as JSON): what a checkpoint file holds, and what worker processes send
    back (a jax-md list itself does not pickle). The slot constants are left out: they derive
    from the list, radii and mobility, and :func:`unpack` recomputes them."""
    leaves, _ = _leaves_with_paths(state.replace(slots=None))
    nbrs = state.neighbors
    info = {
        "version": FORMAT_VERSION,
        "cutoff": state.cutoff,
        "skin": state.skin,
        "max_occupancy": int(nbrs.max_occupancy),
        "cell_list_capacity": None
        if nbrs.cell_list_capacity is None
        else int(nbrs.cell_list_capacity),
        "metadata": metadata or {},
    }
    arrays = {f"leaf{i}": np.asarray(leaf) for i, (_, leaf) in enumerate(leaves)}
    arrays["paths"] = np.asarray([p for p, _ in leaves])
    arrays["info"] = np.asarray(json.dumps(info))
    return arrays


def saved_step(path: str) -> int:
    """The step a checkpoint file was written at, read without rebuilding the state (cheap
    enough to watch a running ensemble's progress); the largest for a batch."""
    with np.load(path) as data:
        paths = [str(p) for p in data["paths"]]
        return int(np.max(data[f"leaf{paths.index('.step')}"]))


def previous_path(path: str) -> str:
    """Where :func:`save` keeps the checkpoint it replaces (``checkpoint.npz`` ->
    ``checkpoint.prev.npz``)."""
    root, ext = os.path.splitext(path)
    return f"{root}.prev{ext}"


def fsync_path(path: str) -> None:
    """Flush a file (or folder) that something else wrote to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


TEMPORARY_PREFIX = ".ckpt-"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def remove_temporaries(folder: str) -> list[str]:
    """Delete the ``.ckpt-*.npz`` temporaries that runs killed while saving left in ``folder``
    (call it when no run is writing there); returns what was removed."""
    gone = []
    for name in os.listdir(folder):
        if name.startswith(TEMPORARY_PREFIX) and name.endswith(".npz"):
            os.remove(os.path.join(folder, name))
            gone.append(name)
    return gone


def save(path: str, state: SimState, metadata: dict | None = None,
         extra: dict | None = None, keep_previous: bool = False) -> None:
    """Write ``state`` to ``path`` atomically (temp file + fsync + rename). ``extra``: more named
    arrays to keep with it (records so far, say), read back by :func:`load_extra`.
    ``keep_previous``: the checkpoint being replaced stays as :func:`previous_path`, the
    fallback of :func:`load_latest` should the new one be damaged later."""
    arrays = pack(state, metadata)
    for name, value in (extra or {}).items():
        arrays[f"extra:{name}"] = np.asarray(value)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TEMPORARY_PREFIX, suffix=".npz", dir=folder)
    # mkstemp makes the file private (0600); a checkpoint is an output like the others
    os.fchmod(fd, 0o666 & ~_umask())
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous and os.path.exists(path):
            # a kill between the two renames leaves the previous checkpoint, which
            # load_latest falls back to
            os.replace(path, previous_path(path))
        os.replace(tmp, path)
        fsync_path(folder)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


class DamagedCheckpointError(WetjaxError):
    """A checkpoint file that cannot be read (truncated, corrupted, or of another format)."""


def _read(path: str) -> dict:
    """All arrays of a checkpoint file, or :class:`DamagedCheckpointError` naming it."""
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        json.loads(str(arrays["info"]))
        return arrays
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, EOFError, ValueError, KeyError, OSError) as err:
        raise DamagedCheckpointError(f"{path} is damaged ({type(err).__name__}: {err})") from None


def load_extra(path: str) -> dict:
    """The ``extra`` arrays :func:`save` kept with the state."""
    return {k[len("extra:"):]: v for k, v in _read(path).items() if k.startswith("extra:")}


def metadata(path: str) -> dict:
    return json.loads(str(_read(path)["info"]))["metadata"]


def load(path: str, scene) -> SimState:
    """Read a checkpoint written by :func:`save` for this scene."""
    return unpack(_read(path), scene, path)


def load_latest(path: str, scene) -> tuple[SimState, dict, str, str | None]:
    """(state, metadata, the file read, a note) from ``path``, or, if that file is missing or
    damaged, from the previous checkpoint :func:`save` kept (the note then says why)."""
    def read(source):
        arrays = _read(source)
        return unpack(arrays, scene, source), json.loads(str(arrays["info"]))["metadata"]

    try:
        return (*read(path), path, None)
    except (FileNotFoundError, DamagedCheckpointError) as err:
        fallback = previous_path(path)
        if not os.path.exists(fallback):
            raise
        reason = "missing" if isinstance(err, FileNotFoundError) else str(err)
        note = f"{path}: {reason}; resuming from the previous checkpoint {fallback}"
        return (*read(fallback), fallback, note)


def unpack(data: dict, scene, source: str = "the packed state") -> SimState:
    """The state from :func:`pack`'s arrays (for this scene)."""
    info = json.loads(str(data["info"]))
    paths = [str(p) for p in data["paths"]]
    arrays = {p: data[f"leaf{i}"] for i, p in enumerate(paths)}
    if info["version"] != FORMAT_VERSION:
        raise ValueError(f"checkpoint format {info['version']} is not {FORMAT_VERSION}")
    cutoff, skin = float(info["cutoff"]), float(info["skin"])
    derivs = arrays[".derivatives"]
    batched = derivs.ndim == 4
    pos = derivs[..., 0, :, :]
    # a list with the right static fields; its arrays are then replaced by the saved ones
    lists, _ = neighbors.allocate_common(
        scene.boundary, cutoff, skin, pos if batched else pos[None]
    )
    template = lists if batched else jax.tree_util.tree_map(lambda x: x[0], lists)
    template = dataclasses.replace(
        template,
        max_occupancy=info["max_occupancy"],
        cell_list_capacity=info["cell_list_capacity"],
    )
    # the pytree structure of the saved state (placeholders), filled below leaf by leaf by path
    optional = {k: (0 if f".{k}" in arrays else None) for k in ("bridges", "ruptures_per_disk")}
    skeleton = SimState(
        derivatives=0, radius=0, mass=0, species=0, mobile=0, neighbors=template,
        reference_position=0, time=0, step=0, books=Books(*([0] * len(Books._fields))),
        failed_step=0, slots=None, cutoff=cutoff, skin=skin, **optional,
    )
    flat, treedef = jax.tree_util.tree_flatten_with_path(skeleton)
    missing = [jax.tree_util.keystr(p) for p, _ in flat if jax.tree_util.keystr(p) not in arrays]
    if missing:
        raise ValueError(f"{source} lacks {missing}")
    leaves = [jnp.asarray(arrays[jax.tree_util.keystr(p)]) for p, _ in flat]
    # the slot constants are derived data: recomputed, so checkpoints of any version agree
    return jax.tree_util.tree_unflatten(treedef, leaves).with_slots()
