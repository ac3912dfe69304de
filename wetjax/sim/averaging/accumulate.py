"""Accumulating a time average: per-block sums in one flat device row per sample inside the
compiled loop, and on the host the open blocks and finished windows (:class:`Averager`,
:class:`Averages`), continued across chunks and checkpoints."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ...model.scene import Scene
from .sampling import _autocorrelation_raw, _scalar_of, clock_of, finish, sample_raw
from .spec import Average

# --------------------------------------------------------------------------- in the loop


def _with_squares(average: Average, raw: dict) -> dict:
    """What a sample adds: the raw arrays and the squares of the directly averaged values."""
    return {"sums": raw, "squares": {n: raw[n]["value"] ** 2 for n in average.direct}}


class FlatLayout(NamedTuple):
    """How one sample's arrays sit in the flat accumulator row (all of them in one vector, so
    a sample is one dynamic-slice update instead of a few per array)."""

    treedef: Any
    shapes: tuple
    sizes: tuple

    def flatten(self, tree, dtype) -> jax.Array:
        leaves = jax.tree_util.tree_leaves(tree)
        return jnp.concatenate([jnp.ravel(jnp.asarray(x, dtype)) for x in leaves]
                               + [jnp.ones(1, dtype)])  # the last entry counts samples

    def unflatten(self, rows) -> dict:
        """{"sums", "squares", "count"} with the leading slot axis of ``rows``."""
        lead = rows.shape[:-1]
        out, start = [], 0
        for shape, size in zip(self.shapes, self.sizes, strict=True):
            out.append(rows[..., start:start + size].reshape(lead + shape))
            start += size
        tree = jax.tree_util.tree_unflatten(self.treedef, out)
        return {**tree, "count": jnp.round(rows[..., start]).astype(jnp.int32)}


def _raw_with_ring(scene, average, state, params, previous, ring):
    raw = sample_raw(scene, average, state, params, previous)
    if average.autocorrelation is not None:
        x = _scalar_of(average.autocorrelation.quantity, state, scene, params)
        raw[average.autocorrelation.name], ring = _autocorrelation_raw(ring, x)
    return raw, ring


def make_sampler(scene: Scene, average: Average, layout: FlatLayout):
    """``sampler(acc, ring, state, params, previous, slot) -> (acc, ring)``: add one sample of
    ``state`` to row ``slot`` of the flat accumulators (:func:`empty_accumulators`)."""

    def sampler(acc, ring, state, params, previous, slot):
        raw, ring = _raw_with_ring(scene, average, state, params, previous, ring)
        row = layout.flatten(_with_squares(average, raw), acc.dtype)
        current = jax.lax.dynamic_index_in_dim(acc, slot, 0, keepdims=False)
        return jax.lax.dynamic_update_index_in_dim(acc, current + row, slot, 0), ring

    return sampler


def empty_accumulators(scene: Scene, average: Average, state, params, n_slots: int, ring):
    """(zero flat accumulators of ``n_slots`` rows, their :class:`FlatLayout`), shaped by
    tracing one sample of ``state`` (unbatched; XLA drops the unused computation; eval_shape
    would compare the neighbour list's static fields, one of which jax-md keeps as an array).
    Counts ride in the rows in floating point: exact up to 2**24 samples per block in float32."""
    raw, _ = _raw_with_ring(scene, average, state, params, clock_of(state), ring)
    leaves, treedef = jax.tree_util.tree_flatten(_with_squares(average, raw))
    shapes = tuple(tuple(jnp.shape(x)) for x in leaves)
    sizes = tuple(int(np.prod(sh)) for sh in shapes)
    layout = FlatLayout(treedef, shapes, sizes)
    return jnp.zeros((n_slots, sum(sizes) + 1), state.time.dtype), layout


def slots_in_chunk(average: Average, samples: int) -> int:
    """How many blocks a chunk of ``samples`` samples can touch (at any alignment)."""
    spb = average.samples_per_block
    return min(samples, (samples - 1) // spb + 2)


# --------------------------------------------------------------------------- on the host


class Averages:
    """The finished windows of a run (host arrays; leading axes [replica,] window).

    ``mean[name]``, ``error[name]`` (standard error of the mean from the block averages) and,
    for directly averaged quantities, ``std[name]`` (standard deviation of the samples);
    ``time_start``/``time_end``/``step_start``/``step_end`` per window; ``centers``: the profile
    bin centres; ``edges[name]``: histogram bin edges; ``blocks[name]``: the block values
    (``keep_blocks``)."""

    def __init__(self, average: Average, context: dict, batched: bool):
        self.average, self.context, self.batched = average, context, batched
        self.mean: dict[str, np.ndarray] = {}
        self.error: dict[str, np.ndarray] = {}
        self.std: dict[str, np.ndarray] = {}
        self.block_values: dict[str, np.ndarray] = {}
        self.time_start = self.time_end = np.zeros(0)
        self.step_start = self.step_end = np.zeros(0, np.int64)
        self.centers = context.get("centers")
        self.edges: dict[str, np.ndarray] = {}

    @property
    def windows(self) -> int:
        return int(np.shape(self.step_end)[-1]) if np.size(self.step_end) else 0

    def __len__(self) -> int:
        return self.windows

    def __repr__(self) -> str:
        return (f"Averages({self.windows} window(s) of {self.average.window} steps: "
                f"{', '.join(self.mean) or 'nothing'})")

    def _axis(self) -> int:
        return 1 if self.batched else 0

    def extend(self, other: Averages) -> None:
        """Append the windows of ``other`` (the same average, later windows)."""
        ax = self._axis()
        for field_name in ("time_start", "time_end", "step_start", "step_end"):
            mine, theirs = getattr(self, field_name), getattr(other, field_name)
            setattr(self, field_name, theirs if not np.size(mine) else
                    np.concatenate([mine, theirs], axis=ax))
        for store in ("mean", "error", "std", "block_values"):
            mine, theirs = getattr(self, store), getattr(other, store)
            for k, v in theirs.items():
                mine[k] = v if k not in mine else np.concatenate([mine[k], v], axis=ax)
        self.edges.update(other.edges)

    def window(self, k: int) -> dict:
        """The values of window ``k`` (negative counts from the end): {name: (mean, error)}."""
        ax = self._axis()
        return {n: (np.take(self.mean[n], k, axis=ax), np.take(self.error[n], k, axis=ax))
                for n in self.mean}

    def distribution(self, name: str, k: int = -1) -> tuple[np.ndarray, np.ndarray]:
        """(probability density, edges) of histogram ``name`` in window ``k`` (normalised over
        the counted values inside the range)."""
        counts = np.take(self.mean[name], k, axis=self._axis())
        edges = self.edges[name]
        total = np.sum(counts, axis=-1, keepdims=True) if counts.ndim <= 2 else np.sum(counts)
        width = np.diff(edges)
        return counts / np.where(total > 0, total, 1.0) / width, edges

    _STORES = ("mean", "error", "std", "block_values", "edges")
    _WINDOW_FIELDS = ("time_start", "time_end", "step_start", "step_end")

    def arrays(self) -> dict[str, np.ndarray]:
        """Every stored array by a flat name (what a checkpoint keeps of a finished plateau);
        :meth:`from_arrays` reads them back exactly."""
        out = {f: np.asarray(getattr(self, f)) for f in self._WINDOW_FIELDS}
        for store in self._STORES:
            out.update({f"{store}/{k}": np.asarray(v) for k, v in getattr(self, store).items()})
        return out

    @classmethod
    def from_arrays(cls, average: Average, context: dict, batched: bool,
                    arrays: dict[str, np.ndarray]) -> Averages:
        """The :class:`Averages` that :meth:`arrays` flattened (for this ``average``)."""
        out = cls(average, context, batched)
        for f in cls._WINDOW_FIELDS:
            setattr(out, f, np.asarray(arrays[f]))
        for name, value in arrays.items():
            store, _, key = name.partition("/")
            if key:
                getattr(out, store)[key] = np.asarray(value)
        return out

    def to_dict(self) -> dict:
        """JSON-ready lists (NaN becomes None)."""
        def clean(a):  # NaN (an empty bin) becomes null below
            return np.asarray(a, float).tolist()
        out = {"window_steps": self.average.window, "blocks": self.average.blocks,
               "sample_every": self.average.sample_every,
               "time_start": clean(self.time_start), "time_end": clean(self.time_end),
               "mean": {k: clean(v) for k, v in self.mean.items()},
               "error": {k: clean(v) for k, v in self.error.items()},
               "std": {k: clean(v) for k, v in self.std.items()}}
        if self.centers is not None:
            out["bin_centers"] = clean(self.centers)
        out["edges"] = {k: clean(v) for k, v in self.edges.items()}
        import json
        return json.loads(json.dumps(out).replace("NaN", "null"))


class Averager:
    """Host side of an :class:`Average` during one run: the open blocks' sums, the windows
    finished so far and the autocorrelation ring. ``origin_step``/``origin_time``: where the
    averaging began (the run's first step); ``dt``: the time step (scalar or per replica)."""

    def __init__(self, scene: Scene, average: Average, origin_step: int, origin_time,
                 dt, batch: int | None):
        self.scene, self.average = scene, average
        self.origin_step = int(origin_step)
        self.origin_time = np.asarray(origin_time, float)
        self.dt = np.asarray(dt, float)
        self.batch = batch
        self.context = average.context(scene)
        self.open: dict[int, dict] = {}  # block -> {"sums", "squares", "count"} (host, float64)
        self.ring = None
        self.done_blocks: dict[int, dict] = {}  # finished blocks of the open window
        self.finished = Averages(average, self.context, batch is not None)
        self._fresh: list[Averages] = []

    def chunk_arguments(self, step: int) -> tuple[int, int]:
        """(number of samples before the chunk starting at ``step``, its first block)."""
        done = (step - self.origin_step) // self.average.sample_every
        return done, done // self.average.samples_per_block

    def add(self, accumulators: dict, first_block: int) -> Averages | None:
        """Add a chunk's per-slot sums; returns the windows this chunk finished (or None)."""
        acc = jax.device_get(accumulators)
        count = np.asarray(acc["count"])
        if self.batch is not None:  # the sample count is the same for every replica
            count = count[0]
        spb = self.average.samples_per_block
        ax = 1 if self.batch is not None else 0
        for k in range(count.shape[0]):
            if count[k] == 0:
                continue
            b = first_block + k
            take = lambda a, k=k: np.take(np.asarray(a, float), k, axis=ax)  # noqa: E731
            part = {"sums": jax.tree_util.tree_map(take, acc["sums"]),
                    "squares": {n: take(v) for n, v in acc["squares"].items()},
                    "count": int(count[k])}
            if b in self.open:
                o = self.open[b]
                o["sums"] = jax.tree_util.tree_map(np.add, o["sums"], part["sums"])
                o["squares"] = {n: o["squares"][n] + part["squares"][n] for n in o["squares"]}
                o["count"] += part["count"]
            else:
                self.open[b] = part
            if self.open[b]["count"] == spb:
                self.done_blocks[b] = self.open.pop(b)
        return self._finish_windows()

    def _finish_windows(self) -> Averages | None:
        nb = self.average.blocks
        made = []
        while True:
            w = min(self.done_blocks) // nb if self.done_blocks else None
            if w is None or not all(w * nb + j in self.done_blocks for j in range(nb)):
                break
            blocks = [self.done_blocks.pop(w * nb + j) for j in range(nb)]
            made.append((w, blocks))
        if not made:
            return None
        out = Averages(self.average, self.context, self.batch is not None)
        ax = 1 if self.batch is not None else 0
        spb = self.average.samples_per_block
        per_window = [self._window(w, blocks, spb) for w, blocks in made]
        for store in ("mean", "error", "std", "block_values"):
            getattr(out, store).update({
                n: np.stack([pw[store][n] for pw in per_window], axis=ax)
                for n in per_window[0][store]})
        steps = self.average.window
        w_idx = np.asarray([w for w, _ in made])
        start = self.origin_step + w_idx * steps
        end = start + steps
        out.step_start, out.step_end = start, end
        t0 = self.origin_time[..., None] if self.batch is not None else self.origin_time
        dt = self.dt[..., None] if (self.batch is not None and self.dt.ndim) else self.dt
        out.time_start = t0 + (start - self.origin_step) * dt
        out.time_end = t0 + (end - self.origin_step) * dt
        if self.batch is not None:
            out.step_start = np.broadcast_to(start, (self.batch, len(made))).copy()
            out.step_end = np.broadcast_to(end, (self.batch, len(made))).copy()
            out.time_start = np.broadcast_to(out.time_start, (self.batch, len(made))).copy()
            out.time_end = np.broadcast_to(out.time_end, (self.batch, len(made))).copy()
        for h in self.average.histograms:
            out.edges[h.name] = h.edges(self.average.bins, self.scene.boundary) \
                if h.quantity != "strongest_force_position" or "centers" in self.context \
                else None
        self.finished.extend(out)
        self._fresh.append(out)
        return out

    def _window(self, w: int, blocks: list[dict], spb: int) -> dict:
        """mean, error, std and block values of one window from its blocks' sums."""
        ctx = self.context
        res = {"mean": {}, "error": {}, "std": {}, "block_values": {}}
        nb = len(blocks)
        for name in self.average.names:
            block_means = [jax.tree_util.tree_map(lambda a: a / spb, b["sums"][name])
                           for b in blocks]
            window_means = jax.tree_util.tree_map(lambda *a: sum(a) / nb, *block_means)
            values = np.stack([np.asarray(finish(self.average, name, m, ctx), float)
                               for m in block_means])
            res["mean"][name] = np.asarray(finish(self.average, name, window_means, ctx), float)
            res["error"][name] = np.std(values, axis=0, ddof=1) / np.sqrt(nb)
            res["block_values"][name] = np.moveaxis(values, 0, 1 if self.batch is not None
                                                    else 0)
            if name in self.average.direct:
                sq = sum(b["squares"][name] for b in blocks) / (nb * spb)
                mean = window_means["value"]
                res["std"][name] = np.sqrt(np.maximum(sq - mean**2, 0.0))
        return res

    def pop_fresh(self) -> Averages | None:
        """The windows finished since the last call (for streaming outputs), or None."""
        if not self._fresh:
            return None
        out = self._fresh[0]
        for more in self._fresh[1:]:
            out.extend(more)
        self._fresh = []
        return out

    def pack(self) -> dict:
        """Everything needed to continue (open blocks, the ring, the origin) as JSON-ready
        lists; floats round-trip exactly through JSON (shortest repr)."""
        def block(v, done):
            return {"count": v["count"], "done": done,
                    "sums": {n: {k: np.asarray(a).tolist() for k, a in parts.items()}
                             for n, parts in v["sums"].items()},
                    "squares": {n: np.asarray(a).tolist() for n, a in v["squares"].items()}}
        blocks = {str(k): block(v, False) for k, v in self.open.items()}
        blocks.update({str(k): block(v, True) for k, v in self.done_blocks.items()})
        ring = None if self.ring is None else [np.asarray(self.ring[0]).tolist(),
                                               np.asarray(self.ring[1]).tolist()]
        return {"blocks": blocks, "ring": ring, "origin_step": self.origin_step,
                "origin_time": self.origin_time.tolist(), "dt": self.dt.tolist()}

    def restore(self, packed: dict) -> None:
        """Continue from :meth:`pack`'s output (a resumed job)."""
        self.open, self.done_blocks = {}, {}
        for k, v in packed["blocks"].items():
            entry = {"count": int(v["count"]),
                     "sums": {n: {p: np.asarray(a, float) for p, a in parts.items()}
                              for n, parts in v["sums"].items()},
                     "squares": {n: np.asarray(a, float) for n, a in v["squares"].items()}}
            (self.done_blocks if v["done"] else self.open)[int(k)] = entry
        ring = packed["ring"]
        if ring is not None:
            dtype = jnp.float64 if self.scene.state_dtype == "float64" else jnp.float32
            self.ring = (jnp.asarray(ring[0], dtype), jnp.asarray(ring[1], jnp.int32))
        self.origin_step = int(packed["origin_step"])
        self.origin_time = np.asarray(packed["origin_time"], float)
        self.dt = np.asarray(packed["dt"], float)
