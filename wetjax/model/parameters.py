"""Continuous parameters of a run: a pytree of scalars that can be vmapped and differentiated.

Everything that only changes numbers (not which code runs) lives here, so changing it between
protocol stages or sweeping it with ``jax.vmap`` never recompiles. Units are the thesis's rescaled
units (section 1.2.4): length = mean disk diameter, mass = disk area, force = f_LB.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..errors import InvalidInputError


class Params(NamedTuple):
    """Continuous parameters. Every field is a float scalar (or a batch of them under vmap).

    Attributes:
      dt: integration time step.
      stiffness: prefactor ``A`` of the spring laws, ``eps = A Ri Rj / (Ri + Rj)`` (section 1.2.2).
      energy_scale: energy prefactor of the Schulz and Lennard-Jones potentials.
      capillary_force: ``f_LB``, the constant pull of a minimal capillary bridge (section 1.2.3).
      rupture_separation: ``S_c``, the surface separation at which a bridge breaks.
      rupture_width: width ``w`` of the optional smooth relaxation of the bridge force near S_c
        (only read when the bridge law has ``smooth=True``; w -> 0 is the exact minimal model).
      drag: background drag coefficient ``b`` of eq. 1.5 (only read when the scene has drag).
      damping: coefficient of the viscoelastic normal damping of eq. 4.3 (thesis: 1).
      gravity: magnitude ``g`` of the tilted gravity.
      tilt: inclination angle ``theta`` in radians; gravity is ``g (sin theta, -cos theta)``.
      drive_amplitude: ``F0`` of the cosine drive of eq. 4.1.
      surface_tension, soulie_a, soulie_b, soulie_c: the Soulie bridge of eq. 1.1,
        ``F = pi gamma sqrt(R1 R2) (exp(a s + b) + c)``.
      top_wall_shift: a channel's top wall stands at ``Channel.top_wall + top_wall_shift``
        (length units; only read where the boundary has a top wall): a traced height, so the
        channel heights of chapter 3 run as one vmapped batch (give the channel the tallest
        wall, ``cell_height`` included, and negative shifts). 0 is the static wall, bit for bit.
    """

    dt: float = 1e-4
    stiffness: float = 1e3
    energy_scale: float = 1.0
    capillary_force: float = 1.0
    rupture_separation: float = 0.01
    rupture_width: float = 0.0
    drag: float = 0.0
    damping: float = 1.0
    gravity: float = 0.0
    tilt: float = 0.0
    drive_amplitude: float = 0.0
    surface_tension: float = 1.0 / math.pi
    soulie_a: float = -20.0
    soulie_b: float = 0.0
    soulie_c: float = 0.0
    top_wall_shift: float = 0.0

    def replace(self, **changes) -> Params:
        """A copy with some fields changed (``params.replace(gravity=0.3)``)."""
        unknown = set(changes) - set(self._fields)
        if unknown:
            raise InvalidInputError(
                f"unknown parameter(s) {sorted(unknown)}; known: {list(self._fields)}"
            )
        return self._replace(**changes)

    def astype(self, dtype) -> Params:
        """All fields as jnp arrays of ``dtype`` (float64 keeps jax-md from down-casting)."""
        import jax.numpy as jnp  # here: the scene file's precheck reads Params without JAX

        return Params(*(jnp.asarray(v, dtype=dtype) for v in self))

    def batch_size(self) -> int | None:
        """Length of the batch axis if any field is an array of rank 1, else None."""
        sizes = {np.shape(v)[0] for v in self if np.ndim(v) == 1}
        if len(sizes) > 1:
            raise InvalidInputError(f"batched parameters have different lengths: {sorted(sizes)}")
        if any(np.ndim(v) > 1 for v in self):
            raise InvalidInputError("parameters must be scalars or 1-D batches")
        return sizes.pop() if sizes else None


NONNEGATIVE = (
    "stiffness",
    "energy_scale",
    "capillary_force",
    "rupture_separation",
    "rupture_width",
    "drag",
    "damping",
    "gravity",
    "surface_tension",
)


def _numeric(name: str, value) -> np.ndarray:
    """``value`` as a float array, or an error naming the field: booleans, strings and other
    non-numbers are refused (``Params(dt="0.0004")`` or ``gravity=True`` are typing mistakes)."""
    raw = np.asarray(value)
    if raw.dtype.kind not in "iuf":
        kind = "a boolean" if raw.dtype.kind == "b" else f"{type(value).__name__} {value!r}"
        raise InvalidInputError(f"parameter {name} must be a real number (or a 1-D batch of "
                                f"them), got {kind}")
    return raw.astype(float)


def validate_params(params: Params) -> None:
    """Host-side check: finite values, positive dt, non-negative physical magnitudes."""
    if not isinstance(params, Params):
        raise InvalidInputError(f"params must be a wetjax.Params, got {type(params).__name__}")
    for name, value in zip(params._fields, params, strict=True):
        arr = _numeric(name, value)
        if not np.all(np.isfinite(arr)):
            raise InvalidInputError(f"parameter {name} is not finite: {value!r}")
        if name == "dt" and np.any(arr <= 0):
            raise InvalidInputError(f"parameter dt must be > 0, got {value!r}")
        if name in NONNEGATIVE and np.any(arr < 0):
            raise InvalidInputError(f"parameter {name} must be >= 0, got {value!r}")
    params.batch_size()


def max_value(value) -> float:
    """Largest entry of a scalar or batched parameter, as a Python float (host only)."""
    return float(np.max(np.asarray(value, dtype=float)))
