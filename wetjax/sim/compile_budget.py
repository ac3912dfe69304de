"""A process's budget of compiled programs: the kernel's limit on memory mappings.

XLA's CPU backend maps every compiled program's code and data sections separately: about 23
mappings per small program (``python benchmarks/map_budget.py``: a worker without this budget
died between 2,601 and 2,800 live programs). Linux refuses a process more than
``vm.max_map_count`` mappings (65,530 by default), so a long-lived process that keeps ~2,700
programs alive -- a test worker after a
hundred tests, an experiment sweeping many time steps -- has its next compilation fail inside
LLVM ("LLVM compilation error: Cannot allocate memory") and XLA then segfaults in
``backend_compile_and_load``. :func:`release_if_near_limit`, called before every run, drops
JAX's compilation caches (and wetjax's own, registered with :func:`register_cache`) when the
process has used ``HEADROOM`` of its mappings: the next calls recompile what they need instead
of crashing.
"""

from __future__ import annotations

import gc
import logging
from collections.abc import Callable

import jax

HEADROOM = 0.6  # the fraction of vm.max_map_count at which the caches are dropped
DEFAULT_MAX_MAP_COUNT = 65530  # Linux's default, where /proc/sys/vm/max_map_count is unreadable

_log = logging.getLogger(__name__)
_caches: list[Callable[[], None]] = []
releases = 0  # how often this process dropped its caches (for tests and logs)


def register_cache(cache_clear: Callable[[], None]) -> Callable[[], None]:
    """Register the ``cache_clear`` of a cache that holds compiled programs (an
    ``functools.lru_cache``'s) so that a release empties it too; returns it unchanged."""
    _caches.append(cache_clear)
    return cache_clear


def map_count() -> int | None:
    """The process's number of memory mappings (None where /proc is not available)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return f.read().count(b"\n")
    except OSError:
        return None


def max_map_count() -> int:
    """The kernel's limit on one process's memory mappings (vm.max_map_count)."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return DEFAULT_MAX_MAP_COUNT


def release() -> None:
    """Drop every cache of compiled programs: JAX's and the registered ones."""
    global releases
    for clear in _caches:
        clear()
    jax.clear_caches()
    gc.collect()
    releases += 1


def release_if_near_limit(headroom: float = HEADROOM) -> bool:
    """Drop the compilation caches if the process has used more than ``headroom`` of its memory
    mappings; returns whether it did. Costs one read of /proc/self/maps (measured:
    1.2 ms at 2,300 mappings)."""
    used = map_count()
    if used is None:
        return False
    limit = max_map_count()
    if used <= headroom * limit:
        return False
    release()
    _log.warning("wetjax: %d of %d memory mappings in use (compiled programs); dropped the "
                 "compilation caches (now %s) so that compiling goes on", used, limit,
                 map_count())
    return True
