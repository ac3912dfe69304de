"""Writing generated results into the documents: a block between ``<!-- name:start -->`` and
``<!-- name:end -->`` markers is replaced wherever it lives (the README or a results page under
docs/; appended under ``title`` if absent), so tables are always regenerated from the JSON a
script wrote, never typed by hand."""

from __future__ import annotations

import argparse
import os
import re
import sys

from wetjax.io.results import OutputExistsError, ResultFiles, exit_code

__all__ = ["OutputExistsError", "RESULTS", "add_force", "exit_code", "refused",
           "replace_readme_block"]

# the result files of this command (one per process): an experiment checks what it will write
# before it computes, and writes through it (wetjax.io.results)
RESULTS = ResultFiles()

README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")


def add_force(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--force", action="store_true",
                    help="replace result files an earlier run wrote (else the run refuses)")


def refused(prog: str, err: Exception) -> int:
    """The one line and the exit code of a run that would have replaced an earlier result."""
    print(f"{prog}: error: {err}", file=sys.stderr)
    return 1


PAGES = [README] + sorted(
    os.path.join(root, name) for root, _, names in os.walk(
        os.path.join(os.path.dirname(README), "docs")) for name in names if name.endswith(".md"))
"""The documents a generated block may live in: the README, docs/*.md, docs/results/*.md."""


def replace_readme_block(name: str, body: str, title: str | None = None,
                         readme: str | None = None) -> str:
    """Put ``body`` between the ``name`` markers of whichever document holds them (the README or
    a page under docs/: a block lives where its markers are), or append them under ``title``
    to ``readme`` (default: the README) if no document has them. Returns the path written."""
    pattern = f"<!-- {re.escape(name)}:start -->.*?<!-- {re.escape(name)}:end -->"
    block = f"<!-- {name}:start -->\n{body}\n<!-- {name}:end -->"
    for path in ([readme] if readme else PAGES):
        if not os.path.exists(path):
            continue
        with open(path) as f:
            text = f.read()
        if re.search(pattern, text, flags=re.S):
            text = re.sub(pattern, lambda _: block, text, flags=re.S)
            break
    else:
        path = readme or README
        with open(path) as f:
            text = f.read()
        text += (f"\n## {title}\n\n" if title else "\n") + block + "\n"
    with open(path, "w") as f:
        f.write(text)
    return path
