"""wetjax: a JAX-vectorized, differentiable simulator of wet granular matter in 2D.

Soft frictionless disks repel when they overlap and are held together by hysteretic capillary
bridges (thesis chapter 1). The package is layered (docs/design.md): ``model`` (the physics),
``sim`` (state, step, runner, observables), ``studies`` (configurations, protocols, pile
theory, yield thresholds, statics, accuracy), ``io`` (scene files, jobs, checkpoints, outputs,
pictures), ``parallel`` (cores and replica ensembles); each imports only from those before it.
The names below are the public API; everything else is internal.

Importing wetjax changes no global JAX setting. Scenes are float64 by default, which needs JAX's
64-bit mode: call :func:`enable_float64` (or set ``JAX_ENABLE_X64=1``) before creating any JAX
array, or build float32 scenes. A float64 scene under 32-bit JAX is refused with that advice.
The one thing done at import is opt-in: if the environment variable ``WETJAX_CORES`` is set, the
process is confined to those cores (:func:`wetjax.parallel.cores.apply_environment`) before
jax-md is imported, because importing jax-md starts XLA's CPU runtime, which sizes its thread
pool from the cores allowed at that moment.
"""

from __future__ import annotations

from .parallel import cores  # first: honour WETJAX_CORES before jax-md starts XLA

cores.apply_environment()

import jax  # noqa: E402

from .errors import (  # noqa: E402
    InvalidInputError,
    LostBridgeError,
    UnstableRunError,
    UnstableTimeStepError,
    WetjaxError,
)
from .io import checkpoint, job, outputs, render, scenefile  # noqa: E402
from .model import bridges, forces, integrators, stability  # noqa: E402
from .model.boundaries import Channel, PeriodicBox  # noqa: E402
from .model.forces import (  # noqa: E402
    CosineDrive,
    LennardJones,
    MinimalBridge,
    Schulz,
    SoulieBridge,
    Spring,
    TiltedGravity,
)
from .model.parameters import Params  # noqa: E402
from .model.particles import Particles, make_particles  # noqa: E402
from .model.scene import Scene  # noqa: E402
from .parallel.replicas import run_replicas  # noqa: E402
from .sim import observables, sharding  # noqa: E402
from .sim.recording import Record  # noqa: E402
from .sim.runner import (  # noqa: E402
    RunResult,
    check_run,
    initial_state,
    initial_states,
    run,
    run_stages,
    simulate,
)
from .sim.state import Books, SimState  # noqa: E402
from .studies import configurations, protocols, statics, theory, yielding  # noqa: E402


def enable_float64() -> None:
    """Switch JAX to 64-bit mode (``jax_enable_x64``), which float64 scenes need. Call it before
    creating any JAX array: arrays made before keep 32 bits."""
    jax.config.update("jax_enable_x64", True)


__all__ = [
    "Books",
    "Channel",
    "CosineDrive",
    "InvalidInputError",
    "LennardJones",
    "LostBridgeError",
    "MinimalBridge",
    "Params",
    "Particles",
    "PeriodicBox",
    "Record",
    "RunResult",
    "Scene",
    "Schulz",
    "SimState",
    "SoulieBridge",
    "Spring",
    "TiltedGravity",
    "UnstableRunError",
    "UnstableTimeStepError",
    "WetjaxError",
    "bridges",
    "check_run",
    "checkpoint",
    "configurations",
    "cores",
    "enable_float64",
    "forces",
    "initial_state",
    "initial_states",
    "integrators",
    "job",
    "make_particles",
    "observables",
    "outputs",
    "protocols",
    "render",
    "run",
    "run_replicas",
    "run_stages",
    "scenefile",
    "sharding",
    "simulate",
    "stability",
    "statics",
    "theory",
    "yielding",
]
