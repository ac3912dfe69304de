"""The accuracy study (experiments/accuracy.py) in rooms: ``common`` (the settings, the gases,
the guard's dt, the work-precision cases with their float64 references), ``analysis`` (pure
functions of the measured rows: the dt at a target energy error, the wall time to a target
trajectory error), one module per group of parts (``energy``: Fig. 1.7; ``work``:
work-precision and float32; ``stability``: the largest stable dt; ``time_steps``: the dt
recommendations), each part a function ``part(cfg, result)`` filling its keys of
figures/accuracy.json; ``tables`` writes the generated blocks of docs/results/accuracy.md.
accuracy.py dispatches the parts through its registry ``PARTS``.

Importing the package selects matplotlib's file backend before any of its modules imports
pyplot.
"""

import matplotlib

matplotlib.use("Agg")
