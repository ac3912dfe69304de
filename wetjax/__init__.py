"""wetjax: a JAX-vectorized, differentiable simulator of wet granular matter in 2D.

Soft frictionless disks repel when they overlap and are held together by hysteretic capillary
bridges (thesis chapter 1). Importing wetjax turns on ``jax_enable_x64`` so that float64 scenes
work; float32 scenes (``Scene(dtype="float32")``) run in single precision regardless.
"""

from . import cores  # first: WETJAX_CORES must confine the process before XLA starts

cores.apply_environment()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from . import (  # noqa: E402
    bridges,
    checkpoint,
    engine,
    forces,
    integrators,
    job,
    neighbors,
    observables,
    outputs,
    protocols,
    render,
    scenefile,
    scenes,
    sharding,
    stability,
    statics,
    theory,
    yielding,
)
from .boundaries import Channel, PeriodicBox  # noqa: E402
from .errors import (  # noqa: E402
    InvalidInputError,
    LostBridgeError,
    UnstableRunError,
    UnstableTimeStepError,
    WetjaxError,
)
from .forces import (  # noqa: E402
    CosineDrive,
    LennardJones,
    MinimalBridge,
    Schulz,
    SoulieBridge,
    Spring,
    TiltedGravity,
)
from .parameters import Params  # noqa: E402
from .particles import Particles, make_particles  # noqa: E402
from .runner import (  # noqa: E402
    RunResult,
    check_run,
    initial_state,
    initial_states,
    run,
    simulate,
)
from .scene import Scene  # noqa: E402
from .state import Books, SimState  # noqa: E402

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
    "cores",
    "job",
    "outputs",
    "scenefile",
    "sharding",
    "engine",
    "forces",
    "initial_state",
    "initial_states",
    "integrators",
    "make_particles",
    "neighbors",
    "observables",
    "protocols",
    "render",
    "scenes",
    "theory",
    "yielding",
    "run",
    "simulate",
    "stability",
    "statics",
]
