"""Every generated block of the results pages, the performance page and the README, rebuilt from
the stored JSON (figures/*.json, benchmarks/results/*.json); nothing is simulated.

    python experiments/regenerate.py            # rewrite the blocks (and replot from the JSON)
    python experiments/regenerate.py --check    # the same in a scratch copy of the tree: exit 1
                                                # naming every document that would change

Each step is a command the results pages name (a summary, a replot, a ``--readme-only``), run in
the order the blocks depend on each other: the chapters' tables first, the README's summaries of
them last. tests/test_readme.py runs ``--check``.
"""

from __future__ import annotations

import argparse
import difflib
import os
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# (what, command relative to the tree's root); every one reads stored JSON only
STEPS = (
    ("chapter 1: the accuracy study's tables", ["experiments/accuracy.py", "--only", "readme"]),
    ("chapter 2: critical angles against the pile's threshold",
     ["experiments/pile_thresholds.py", "--replot"]),
    ("chapter 2: the wet bidisperse pile",
     ["experiments/wet_bidisperse.py", "--replot", "--force"]),
    ("chapter 2: the claims table", ["experiments/results_table.py"]),
    ("chapter 3: the tables", ["experiments/chapter3.py", "--summary", "--readme"]),
    ("chapter 3: the full setting's summary",
     ["experiments/chapter3.py", "--full", "--summary", "--readme", "--out", "figures/full"]),
    ("chapter 4: the table", ["experiments/chapter4.py", "--summary", "--readme"]),
    ("chapter 4: the full setting's table",
     ["experiments/chapter4.py", "--full", "--summary", "--readme", "--out", "figures/full"]),
    ("performance: speed against peers, cost growth", ["benchmarks/compare.py", "--readme-only"]),
    ("performance: wetjax and LAMMPS on one core", ["benchmarks/peer_ratio.py", "--readme-only"]),
    ("performance: the gradient's cost", ["benchmarks/gradient_cost.py", "--readme-only"]),
    ("the README's summaries and the pages' figure lists", ["experiments/readme_summary.py"]),
)

COPIED = ("README.md", "docs", "figures", "experiments", "benchmarks")


def documents(root: str) -> dict[str, str]:
    """Every markdown document a step may rewrite: path relative to ``root`` -> text."""
    paths = [os.path.join(root, "README.md")]
    for folder, _, names in os.walk(os.path.join(root, "docs")):
        paths += [os.path.join(folder, n) for n in names if n.endswith(".md")]
    out = {}
    for path in sorted(paths):
        with open(path) as f:
            out[os.path.relpath(path, root)] = f.read()
    return out


def run_steps(root: str) -> None:
    """Run every step in the tree at ``root``; a failing step ends with its output."""
    env = dict(os.environ, MPLBACKEND="Agg")
    for what, command in STEPS:
        path = os.path.join(root, command[0])
        args = [a if not a.startswith("figures") else os.path.join(root, a) for a in command[1:]]
        done = subprocess.run([sys.executable, path, *args], cwd=os.path.dirname(path),
                              capture_output=True, text=True, env=env)
        if done.returncode:
            raise SystemExit(f"regenerate: {what} (`{' '.join(command)}`) failed with exit "
                             f"{done.returncode}:\n{done.stdout[-2000:]}{done.stderr[-3000:]}")


def scratch_copy(into: str) -> str:
    """A copy of the tree's documents, experiments, benchmarks and figures under ``into``."""
    for name in COPIED:
        source, target = os.path.join(ROOT, name), os.path.join(into, name)
        if os.path.isdir(source):
            shutil.copytree(source, target, ignore=shutil.ignore_patterns(
                "__pycache__", ".lammps", "*.pyc"))
        else:
            shutil.copy2(source, target)
    return into


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true",
                    help="regenerate in a scratch copy; exit 1 if any document would change")
    args = ap.parse_args(argv)
    if not args.check:
        run_steps(ROOT)
        return 0
    before = documents(ROOT)
    with tempfile.TemporaryDirectory(prefix="wetjax-regenerate-") as tmp:
        run_steps(scratch_copy(tmp))
        after = documents(tmp)
    stale = [p for p in before if after.get(p) != before[p]]
    for path in stale:
        diff = difflib.unified_diff(before[path].splitlines(), after[path].splitlines(),
                                    f"{path} (stored)", f"{path} (regenerated)", lineterm="")
        print("\n".join(list(diff)[:40]))
    if stale:
        print(f"regenerate --check: {len(stale)} document(s) differ from what the stored JSON "
              f"gives: {', '.join(stale)}; run python experiments/regenerate.py")
        return 1
    print(f"regenerate --check: {len(before)} documents as the stored JSON gives them")
    return 0


if __name__ == "__main__":
    sys.exit(main())
