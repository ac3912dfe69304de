"""Writes frozen_box_L8.npz: a wet solid of the chapter-4 box (phi = 0.70, L = 8, seed 0, Table
4.1 preparation at dt = 5e-4), fluidized at F0 = 0.03 for t = 50 and frozen at F0 = 0.01 (below
F_s ~ 0.15 / L) for t = 120: positions, radii, species and its bridges (k, 2), ~4 per disk.
Run: python tests/data/make_frozen_box.py (about 2 minutes on one core)."""

import os

import numpy as np

import wetjax as wj
from wetjax import driven_box as box

wj.enable_float64()
p = wj.protocols.isochoric_box(0.70, 8.0, seed=0, dt=5e-4)
params = p.params.replace(dt=5e-4)
state = wj.run(p.scene, p.state, params.replace(drive_amplitude=0.03), 100_000).state
state = wj.run(p.scene, state, params.replace(drive_amplitude=0.01), 240_000).state
np.savez(os.path.join(os.path.dirname(os.path.abspath(__file__)), "frozen_box_L8.npz"),
         position=np.asarray(state.position), radius=np.asarray(state.radius),
         species=np.asarray(state.species), bridged=box.bridged_pairs(state),
         time=float(state.time))
