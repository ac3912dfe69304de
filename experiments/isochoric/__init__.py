"""The chapter-4 experiment (experiments/chapter4.py) in rooms: ``common`` (paths, the settings
read from ``settings/*.toml``, writing and refusing files, logging, the shared protocols),
``analysis`` (pure fits, brackets, seed spreads and verdicts on the stored JSON, unit-tested in
tests/test_chapter4_analysis.py), one module per group of parts (``ensemble``, ``dry``,
``loop``, ``thesis_n``, ``statics``, ``profiles``, ``sizes``, ``rupture``), each part a function
``part(args, settings)`` writing its JSON into ``args.out``; ``summary`` merges the parts into
isochoric.json and ``rows`` writes the results-page table. chapter4.py dispatches the parts
through its registry ``PARTS``.

Importing the package selects matplotlib's file backend and wetjax's float64 before any of its
modules imports pyplot or wetjax's studies.
"""

import matplotlib

matplotlib.use("Agg")

import wetjax as _wj  # noqa: E402

_wj.enable_float64()
