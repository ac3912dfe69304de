"""The progress bar of a run on an interactive terminal (compiling, simulated time, disk-steps
per second, time left), shared by several runs."""

from __future__ import annotations

import sys
import time as _time

from . import sharding

# host values of state arrays: a plain np.asarray, or a gather when the batch is split over
# several processes (wetjax.parallel.distributed)
_host = sharding.to_host



class Progress:
    """A one-line progress bar on interactive terminals: simulated time, disk-steps per second and
    the time left, the line cleared before each rewrite. The first chunk of a run includes its
    compilation, so the bar says "compiling" until it ends and measures the rate from there on;
    :meth:`note` puts a message (a recompilation after the neighbour list grew) on the line.
    ``done``: steps already done before this bar started (a resumed job); ``stream``: where to
    write (default standard error; only a terminal gets a bar unless ``force``)."""

    CLEAR = "\r\033[K"  # carriage return, then erase to the end of the line

    def __init__(self, enabled: bool, total_steps: int, n_disks: int, done: int = 0,
                 stream=None, force: bool = False):
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled and (force or self.stream.isatty())
        self.total, self.n = total_steps, n_disks
        self.done = done
        self.rate_from: tuple[float, int] | None = None  # (clock, steps done) after chunk 1
        self.message = ""
        self.recompiling = False

    def _write(self, text: str, end: bool = False) -> None:
        if self.enabled:
            self.stream.write(self.CLEAR + text + ("\n" if end else ""))
            self.stream.flush()

    def begin(self, chunk_steps: int | None = None) -> None:
        """Before the first chunk of a run (when it is compiled); ``chunk_steps``: its length."""
        if self.rate_from is None:
            steps = self.total if chunk_steps is None else min(chunk_steps, self.total)
            self._write(f"compiling and running the first chunk ({steps} of {self.total} "
                        f"steps, {self.n} disks) ...")

    def note(self, message: str, recompiles: bool = True) -> None:
        """A message shown with the next update (and now). ``recompiles``: the next chunk
        includes a compilation, so the rate and the time left restart after it."""
        self.message = message
        self.recompiling = self.recompiling or recompiles
        self._write(message)

    def update(self, steps: int, sim_time: float) -> None:
        self.done += steps
        now = _time.perf_counter()
        frac = self.done / max(self.total, 1)
        bar = "#" * int(30 * min(frac, 1.0))
        head = f"[{bar:<30}] t={sim_time:.4g}"
        if self.rate_from is None or self.recompiling:  # this chunk included a compilation
            self.rate_from = (now, self.done)
            self.recompiling = False
            text = f"{head} (compiled; rate from the next chunk on)"
        else:
            clock, start = self.rate_from
            elapsed = max(now - clock, 1e-9)
            rate = (self.done - start) * self.n / elapsed
            left = (self.total - self.done) * elapsed / max(self.done - start, 1)
            text = f"{head} {rate:.3g} disk-steps/s, {left:.0f} s left"
        if self.message:
            text, self.message = f"{text}; {self.message}", ""
        self._write(text, end=self.done >= self.total)
