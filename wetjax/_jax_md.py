"""jax-md's submodules load on first use.

jax-md's package ``__init__`` imports every submodule: ``energy`` (which pulls in ``nn``, e3nn and
scipy) and ``rigid_body``, which runs jitted code at import. That costs every process that
simulates ~11 s before its first step (13.7 s to import jax-md against 2.3 s for jax and the
submodules below: ``python benchmarks/import_time.py``, one core), while wetjax needs only
``partition``, ``space``, ``dataclasses`` and ``util`` (and ``minimize`` in the statics).
:func:`install` puts the package in ``sys.modules`` without running its ``__init__`` and
loads each submodule when it is first named (PEP 562's module ``__getattr__``), so
``from jax_md import partition`` loads ``partition`` and what it imports.
``import jax_md; jax_md.energy`` still works, loading ``energy`` then. Nothing is done when
jax-md was imported already, or cannot be found.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys


def install() -> None:
    """Register jax-md as a lazily loaded package (cheap: finds it, imports nothing)."""
    if "jax_md" in sys.modules:
        return
    spec = importlib.util.find_spec("jax_md")
    if spec is None or spec.submodule_search_locations is None:
        return
    package = importlib.util.module_from_spec(spec)  # __path__ and __spec__, no code run

    def __getattr__(name: str):  # noqa: N807 -- PEP 562's name
        if name.startswith("__"):
            raise AttributeError(name)
        try:
            return importlib.import_module(f"jax_md.{name}")
        except ModuleNotFoundError as err:
            raise AttributeError(f"module 'jax_md' has no attribute {name!r}") from err

    package.__getattr__ = __getattr__
    sys.modules["jax_md"] = package
