"""wetjax: a JAX-vectorized, differentiable simulator of wet granular matter in 2D.

Soft frictionless disks repel when they overlap and are held together by hysteretic capillary
bridges (thesis chapter 1). The package is layered (docs/design.md): ``model`` (the physics),
``sim`` (state, step, runner, observables), ``io`` (file formats: outputs, checkpoints, result
files, pictures), ``studies`` (configurations, protocols, pile theory, yield thresholds,
statics, accuracy), ``jobs`` (scene files and running them), ``parallel`` (cores and replica
ensembles); each imports only from those before it.
The names below are the public API; everything else is internal.

Importing wetjax changes no global JAX setting. Scenes are float64 by default, which needs JAX's
64-bit mode: call :func:`enable_float64` (or set ``JAX_ENABLE_X64=1``) before creating any JAX
array, or build float32 scenes. A float64 scene under 32-bit JAX is refused with that advice.
The one thing done at import is opt-in: if the environment variable ``WETJAX_CORES`` is set, the
process is confined to those cores (:func:`wetjax.parallel.cores.apply_environment`) before
jax-md is imported, because importing jax-md starts XLA's CPU runtime, which sizes its thread
pool from the cores allowed at that moment.

The names are loaded on first use (``wj.run`` imports the runner, and jax-md with it): importing
wetjax itself is cheap, so the command line answers ``--help``, ``examples`` and scene-file
errors without loading the engine.
"""

from __future__ import annotations

from importlib import import_module

from . import _jax_md
from .parallel import cores  # first: honour WETJAX_CORES before jax-md starts XLA

cores.apply_environment()
_jax_md.install()  # jax-md's submodules load on first use (wetjax/_jax_md.py)

# public name -> (module, attribute; None: the module itself)
_PUBLIC = {
    "FlowTooFastError": ("errors", "FlowTooFastError"),
    "EnergyGrowthError": ("errors", "EnergyGrowthError"),
    "InvalidInputError": ("errors", "InvalidInputError"),
    "LostBridgeError": ("errors", "LostBridgeError"),
    "UnstableRunError": ("errors", "UnstableRunError"),
    "UnstableTimeStepError": ("errors", "UnstableTimeStepError"),
    "WetjaxError": ("errors", "WetjaxError"),
    "checkpoint": ("io.checkpoint", None),
    "job": ("jobs.job", None),
    "outputs": ("io.outputs", None),
    "render": ("io.render", None),
    "scenefile": ("jobs.scenefile", None),
    "bridges": ("model.bridges", None),
    "forces": ("model.forces", None),
    "integrators": ("model.integrators", None),
    "stability": ("model.stability", None),
    "Channel": ("model.boundaries", "Channel"),
    "PeriodicBox": ("model.boundaries", "PeriodicBox"),
    "Boundary": ("model.boundaries", "Boundary"),
    "RepulsionLaw": ("model.forces", "RepulsionLaw"),
    "BridgeLaw": ("model.forces", "BridgeLaw"),
    "BodyForce": ("model.forces", "BodyForce"),
    "CosineDrive": ("model.forces", "CosineDrive"),
    "LennardJones": ("model.forces", "LennardJones"),
    "MinimalBridge": ("model.forces", "MinimalBridge"),
    "Schulz": ("model.forces", "Schulz"),
    "SoulieBridge": ("model.forces", "SoulieBridge"),
    "Spring": ("model.forces", "Spring"),
    "TiltedGravity": ("model.forces", "TiltedGravity"),
    "Params": ("model.parameters", "Params"),
    "Particles": ("model.particles", "Particles"),
    "make_particles": ("model.particles", "make_particles"),
    "Scene": ("model.scene", "Scene"),
    "run_replicas": ("parallel.replicas", "run_replicas"),
    "observables": ("sim.observables", None),
    "sharding": ("sim.sharding", None),
    "Observable": ("sim.observables", "Observable"),
    "Record": ("sim.recording", "Record"),
    "Average": ("sim.averaging", "Average"),
    "Averages": ("sim.averaging", "Averages"),
    "Bins": ("sim.averaging", "Bins"),
    "Histogram": ("sim.averaging", "Histogram"),
    "Autocorrelation": ("sim.averaging", "Autocorrelation"),
    "RunResult": ("sim.runner", "RunResult"),
    "replicate": ("sim.initial", "replicate"),
    "ramp": ("studies.ramps", "ramp"),
    "ramp_values": ("studies.ramps", "ramp_values"),
    "steady": ("studies.steady", "steady"),
    "phase": ("studies.steady", "phase"),
    "until_steady": ("studies.steady", "until_steady"),
    "check_run": ("sim.chunks", "check_run"),
    "initial_state": ("sim.initial", "initial_state"),
    "initial_states": ("sim.initial", "initial_states"),
    "run": ("sim.runner", "run"),
    "run_stages": ("sim.stages", "run_stages"),
    "Differentiation": ("sim.differentiation", "Differentiation"),
    "REVERSE": ("sim.differentiation", "REVERSE"),
    "FORWARD": ("sim.differentiation", "FORWARD"),
    "Stage": ("sim.stages", "Stage"),
    "StageHooks": ("sim.stages", "StageHooks"),
    "simulate": ("sim.chunks", "simulate"),
    "Books": ("sim.state", "Books"),
    "SimState": ("sim.state", "SimState"),
    "configurations": ("studies.configurations", None),
    "protocols": ("studies.protocols", None),
    "statics": ("studies.statics", None),
    "theory": ("studies.theory", None),
    "yielding": ("studies.yielding", None),
    "ramps": ("studies.ramps", None),
    "driven_box": ("studies.driven_box", None),
    "channel": ("studies.channel", None),
    "calibration": ("studies.calibration", None),
    "steady_states": ("studies.steady", None),
    "averaging": ("sim.averaging", None),
}
_LAYERS = ("model", "sim", "io", "studies", "jobs", "parallel", "errors", "cli")


def __getattr__(name: str):
    if name in _PUBLIC:
        module, attribute = _PUBLIC[name]
        found = import_module(f"{__name__}.{module}")
        value = found if attribute is None else getattr(found, attribute)
    elif name in _LAYERS:
        value = import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # loaded once
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC) | set(_LAYERS))


def enable_float64() -> None:
    """Switch JAX to 64-bit mode (``jax_enable_x64``), which float64 scenes need. Call it before
    creating any JAX array: arrays made before keep 32 bits."""
    import jax

    jax.config.update("jax_enable_x64", True)


__all__ = sorted([*_PUBLIC, "enable_float64"])
