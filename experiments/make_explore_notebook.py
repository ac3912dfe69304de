# ruff: noqa: E501, E402, I001
"""Writes experiments/explore.ipynb (the notebook is generated so that its code stays reviewable:
``python experiments/make_explore_notebook.py``), then executes it and stores it with its
outputs (``--no-execute``: the cells only). Figures use Jupyter's own inline backend, so they
show in a notebook; nothing here selects a backend."""
import nbformat as nbf
nb = nbf.v4.new_notebook()
md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
nb.cells = [
md("""# Exploring wetjax: a wet pile on an incline

Build a wet pile, sweep its tilt as one batched (vmapped) program, find the critical angles of
several dry piles in one vmapped program, find a yield threshold with a gradient, calibrate the
bridge force against it, and look at it. Sizes are small so that this runs top to bottom in CI;
raise `LAYERS` and `T_HOLD` for real work. Units: length = mean disk diameter, force = f_LB
(thesis section 1.2.4)."""),
code("""import math

import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

import wetjax as wj
from wetjax import configurations as scenes
from wetjax import render, theory, yielding

wj.enable_float64()  # float64 scenes (the default) need JAX's 64-bit mode

LAYERS, PER_LAYER, T_HOLD = 1, 6, 3.0
SEEDS, TILT_STEP = 3, 2.0  # section 2b: dry piles, and the tilt grid's step in degrees"""),
md("## 1. A wet isostatic pile (chapter 2)\nOne layer of disks in the valleys of an immobilized floor, gap 0.125, minimal capillary bridges."),
code("""particles, channel = scenes.regular_pile(LAYERS, per_layer=PER_LAYER)
scene = wj.Scene(channel, bridges="minimal", drag=True, body_forces="gravity")
theta_c = theory.critical_angle(0.5, 0.125)
print(f"{particles.n} disks, theta_c = {math.degrees(theta_c):.2f} deg (eq. 2.1)")
fig, ax = plt.subplots(figsize=(6, 2.5))
state0 = wj.initial_state(scene, particles, wj.Params(dt=5e-4))
render.draw(ax, scene, state0, title="t = 0: blue = bridged, maroon = immobilized")
plt.show()"""),
md("## 2. Sweep the tilt with vmap\nAll tilts at g = 2 in one compiled program; the pile yields where eq. 2.6 puts g_c below 2."),
code("""tilts = np.radians([40.0, 50.0, 60.0, 75.0, 90.0])
params = wj.Params(dt=5e-4, gravity=2.0, tilt=tilts, drag=0.5, rupture_separation=0.01)
result = yielding.yields(scene, particles, params, t_end=T_HOLD)
mass = math.pi / 4
for t, y, d in zip(tilts, result.yielded, result.displacement, strict=True):
    g_c = theory.critical_gravity(LAYERS, t, theta_c, mass)
    print(f"tilt {math.degrees(t):4.0f} deg: yielded={bool(y)!s:5}  displacement {d:7.3f}"
          f"   theory g_c = {g_c:.3f}")"""),
md("## 2b. Critical angles over seeds, one vmapped program\nSmall dry bidisperse piles of `SEEDS` = 3 seeds (Table 2.1's protocol, shortened; 30 disks, about five layers, hold steeper than the thesis's 200-disk piles), each tilted to every angle of a grid under g = 0.15 with b = 0: seeds x tilts replicas run as one compiled program, and each pile's critical angle lies between its last holding and first yielding tilt (Fig. 2.14 does this with 20 piles of 200 disks, `experiments/critical_angles.py`)."),
code("""piles = [wj.protocols.sedimented_pile(30, width=6.0, seed=k, bridges=False,
                                     times=(5.0, 15.0, 20.0)) for k in range(SEEDS)]
grid = np.arange(2.0, 30.1, TILT_STEP)  # degrees
channel_all = yielding.common_channel(piles)  # one channel that fits every pile
dry = wj.Scene(channel_all, drag=True, body_forces="gravity")
sweep = wj.Params(dt=5e-4, gravity=0.15, drag=0.0, tilt=np.tile(np.radians(grid), len(piles)))
seen = yielding.yields(dry, [pile for pile, _ in piles for _ in grid], sweep, t_end=20.0)
moved = np.asarray(seen.yielded).reshape(len(piles), grid.size)
for k, (row, b) in enumerate(zip(moved, yielding.grid_brackets(grid, moved), strict=True)):
    where = (f"between {b.low:g} and {b.high:g} deg" if b.low is not None and b.high else
             "below the grid" if b.high else "above the grid")
    print(f"seed {k}: critical angle {where}  (yielded: {''.join('x' if y else '.' for y in row)})")"""),
md("## 3. The threshold from a gradient\nNewton on the smooth runaway criterion, with `jax.grad` through the run (Hertz contacts and the smoothed bridge keep the run differentiable), plus dg_c/dS_c by implicit differentiation. The load is applied quasi-statically (settle untilted, then ramp the tilt): switching a tilted gravity on at once makes soft Hertz piles bounce past S_c and roughly halves their threshold."),
code("""smooth = scene.with_(repulsion="hertz", bridges="minimal_smooth")
tilt = math.radians(70.0)
g_theory = theory.critical_gravity(LAYERS, tilt, theta_c, mass)
p = wj.Params(dt=5e-4, drag=0.5, tilt=tilt, rupture_separation=0.01, rupture_width=1e-3)
loading = yielding.Loading(settle_time=2.0, ramp_time=2.0, ramp_stages=10, settle_ramp_stages=5)
found = yielding.gradient_threshold(smooth, particles, p, "gravity", 1.2 * g_theory,
                                    bracket=(0.5 * g_theory, 2.0 * g_theory), t_end=T_HOLD,
                                    tolerance=0.02, sensitivity_to=("rupture_separation",),
                                    loading=loading)
print(f"g_c = {found.value:.4f} from {found.runs} gradient runs; eq. 2.6: {g_theory:.4f}")
# a six-disk layer held for t = 3 is a small, soft test: its runaway criterion still feels S_c
# (bridges stretch while it creeps); experiments/threshold_gradients.py measures a 2-layer,
# 16-disk pile, where dg_c/dS_c is ~0 as in Fig. 2.12
print(f"dg_c/dS_c = {found.sensitivities['rupture_separation']:.3g}")"""),
md("## 3b. Calibration\nFit a model parameter so that computed thresholds match measured ones. The \"measurement\" here is the threshold just found (made with f_LB = 1); `calibration.fit_thresholds` starts at f_LB = 0.7 and fits log f_LB by relative least squares, each step an optax Gauss-Newton transformation fed the threshold's implicit derivative d g_c / d f_LB. Any optax optimizer can be passed instead (`optimizer=optax.adam(0.1)`); real targets would be a measured g_c(theta) curve at several tilts (`experiments/calibrate_rupture.py` recovers S_c of a bidisperse pile that way)."),
code("""from wetjax import calibration

model = calibration.pile_thresholds(smooth, particles, p, [tilt], ("capillary_force",),
                                    guess=[0.7 * found.value], t_end=T_HOLD, tolerance=0.02,
                                    bracket=(0.3 * g_theory, 2.0 * g_theory), loading=loading)
fit = calibration.fit_thresholds(model, [found.value], {"capillary_force": 0.7},
                                 tolerance=0.02, max_evaluations=5)
print(f"target g_c = {found.value:.4f} (f_LB = 1); recovered f_LB = "
      f"{fit.values['capillary_force']:.3f} in {fit.evaluations} evaluations ({fit.stopped})")"""),
md("## 4. Watch it fail\nAbove the threshold the layer slides off its floor: a snapshot and a GIF."),
code("""params = wj.Params(dt=5e-4, gravity=1.5 * g_theory, tilt=tilt, rupture_separation=0.01)
state = wj.initial_state(scene, particles, params)
frames = []
for _ in range(8):
    state = wj.run(scene, state, params, 500).state
    frames.append(wj.outputs.snapshot(state))
fig, ax = plt.subplots(figsize=(6, 2.5))
render.draw(ax, scene, state, velocities=True, title=f"t = {float(state.time):.2f}")
plt.show()
render.movie("explore.gif", channel, frames, fps=4)
display(Image(filename="explore.gif"))"""),
]
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
import os
import sys
here = os.path.dirname(os.path.abspath(__file__))
if "--no-execute" not in sys.argv:
    from nbclient import NotebookClient
    NotebookClient(nb, timeout=900, kernel_name="python3",
                   resources={"metadata": {"path": here}}).execute()
nbf.write(nb, os.path.join(here, "explore.ipynb"))
