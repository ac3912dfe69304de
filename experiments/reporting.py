"""Writing generated results into README.md: a block between ``<!-- name:start -->`` and
``<!-- name:end -->`` markers is replaced (or appended under ``title``), so tables in the README
are always regenerated from the JSON a script wrote, never typed by hand."""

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


def replace_readme_block(name: str, body: str, title: str | None = None,
                         readme: str = README) -> None:
    """Put ``body`` between the ``name`` markers of the README (appending them if absent)."""
    with open(readme) as f:
        text = f.read()
    block = f"<!-- {name}:start -->\n{body}\n<!-- {name}:end -->"
    pattern = f"<!-- {re.escape(name)}:start -->.*?<!-- {re.escape(name)}:end -->"
    if re.search(pattern, text, flags=re.S):
        text = re.sub(pattern, lambda _: block, text, flags=re.S)
    else:
        text += (f"\n## {title}\n\n" if title else "\n") + block + "\n"
    with open(readme, "w") as f:
        f.write(text)
