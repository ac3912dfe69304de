"""Result files of a script (an experiment or a benchmark): written atomically, and never
replacing a file this command did not write itself unless told to (``force``).

A script makes one :class:`ResultFiles`, checks the files it is going to write before it
computes anything (:meth:`ResultFiles.check`), and writes through it; a file it wrote earlier
in the same run may be rewritten (a part that writes as it goes). A refusal is an
:class:`OutputExistsError` naming the file and the way out (``--force`` or another folder).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable
from typing import Any

from ..errors import InvalidInputError


class OutputExistsError(InvalidInputError):
    """A result file exists that this run did not write and was not told to replace (a
    request to refuse, like an existing ``--out`` folder of ``wetjax run``)."""


class ResultFiles:
    """The files one command writes. ``force``: replace existing files (the user said so)."""

    def __init__(self, force: bool = False):
        self.force = bool(force)
        self.written: set[str] = set()

    def check(self, *paths: str | Iterable[str]) -> None:
        """Raise :class:`OutputExistsError` for the first path that exists, was not written by
        this run, and may not be replaced. Call it before the work that ends in the write."""
        for path in _flatten(paths):
            full = os.path.abspath(path)
            if os.path.exists(full) and full not in self.written and not self.force:
                raise OutputExistsError(
                    f"{path} exists (written by an earlier run); pass --force to replace it, or "
                    "write to another folder")

    def claim(self, path: str) -> str:
        """Check ``path`` and record it as this run's (for writers of their own, e.g. a
        checkpoint); returns the path."""
        self.check(path)
        self.written.add(os.path.abspath(path))
        return path

    def regenerate(self, *paths: str | Iterable[str]) -> None:
        """Mark ``paths`` as views this run redraws from stored data (a figure replotted from its
        JSON): they may be replaced without ``force``, since no data is lost."""
        self.written.update(os.path.abspath(p) for p in _flatten(paths))

    def replace(self, path: str, write: Callable[[str], None]) -> str:
        """``write(tmp)`` into a temporary file beside ``path``, then move it over ``path``
        (no half-written file is ever left under the final name)."""
        self.claim(path)
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        tmp = f"{path}.{os.getpid()}.tmp"  # per process: two writers never share a temporary
        write(tmp)
        os.replace(tmp, path)
        return path

    def write_json(self, path: str, data: Any, default: Callable | None = None,
                   indent: int = 1) -> str:
        def write(tmp):
            with open(tmp, "w") as f:
                json.dump(data, f, indent=indent, default=default)
        return self.replace(path, write)

    def write_text(self, path: str, text: str) -> str:
        def write(tmp):
            with open(tmp, "w") as f:
                f.write(text)
        return self.replace(path, write)

    def save_figure(self, fig, path: str, **savefig_kwargs) -> str:
        fmt = os.path.splitext(path)[1].lstrip(".") or "png"
        return self.replace(path, lambda tmp: fig.savefig(tmp, format=fmt, **savefig_kwargs))


def exit_code(main: Callable[[], int], prog: str) -> int:
    """``main()``'s exit code, or 1 with one line on stderr where it refused to replace an
    earlier run's file (the scripts' shared ending)."""
    import sys

    try:
        return main()
    except OutputExistsError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 1


def _flatten(paths) -> list[str]:
    out = []
    for p in paths:
        if isinstance(p, (str, os.PathLike)):
            out.append(os.fspath(p))
        else:
            out.extend(_flatten(p))
    return out
