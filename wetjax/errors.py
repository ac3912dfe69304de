"""Exceptions raised by wetjax.

Every check on user input happens on the host, before anything is traced or compiled, and
raises :class:`InvalidInputError` with the offending name and the reason.
"""

from __future__ import annotations

from typing import Any


class WetjaxError(Exception):
    """Base class of all wetjax errors."""


class InvalidInputError(WetjaxError, ValueError):
    """A scene, a parameter set or a particle configuration is not acceptable."""


class UnstableTimeStepError(InvalidInputError):
    """The time step exceeds the stability estimate of the stiffest contact."""

    def __init__(self, message: str, safe_dt: float):
        super().__init__(message)
        self.safe_dt = safe_dt


class UnstableRunError(WetjaxError, RuntimeError):
    """A run produced NaN or inf, or a disk jumped more than its radius in one step.

    Attributes:
      step: the first step (counted from the start of the simulation) whose result was not
        finite.
      time: the simulated time reached before that step.
      last_good_state: the state just before the failing step.
      records: observables recorded up to the failure (host numpy arrays).
    """

    def __init__(self, step: int, time: float, last_good_state: Any, records: Any = None,
                 message: str | None = None):
        super().__init__(message or (
            f"the run became unstable at step {step}, time {time:.6g} (non-finite values or a "
            "disk jumping more than its radius in one step); "
            "the last good state is attached as .last_good_state. Reduce the time step "
            "(see wetjax.stability.max_stable_time_step) or check the forces."
        ))
        self.step = step
        self.time = time
        self.last_good_state = last_good_state
        self.records = records


class FlowTooFastError(UnstableRunError):
    """Disks move so fast relative to each other that one step carries a pair further than the
    neighbour list's margin allows: the time step chosen at rest is too large for the flow the
    run has reached. ``speed`` is the largest relative speed bound found."""

    def __init__(self, step: int, time: float, last_good_state: Any, records: Any,
                 speed: float, dt: float, skin: float):
        safe = FLOW_SKIN_FRACTION * skin / speed
        super().__init__(step, time, last_good_state, records, message=(
            f"the flow got too fast for dt = {dt:.3g} by step {step} (t = {time:.6g}): disks "
            f"move at up to {speed:.4g} relative to each other, {speed * dt:.3g} per step, more "
            f"than {FLOW_SKIN_FRACTION:g} of the neighbour skin {skin:g}, so bridged pairs could "
            f"leave the list unseen; continue from the attached state with dt <= {safe:.3g}"))
        self.speed, self.dt, self.safe_dt = speed, dt, safe


FLOW_SKIN_FRACTION = 0.5  # the most of the skin a pair may close or open in one step


class EnergyGrowthError(UnstableRunError):
    """A chunk of steps created energy: the total energy grew by more than a tenth of the
    energies involved beyond the work of the body forces minus what the books dissipated. No
    step jumped or went non-finite, so the exact step is not known: ``step`` is the chunk's
    first, ``last_good_state`` the state there, ``end_step`` where the growth was seen."""

    def __init__(self, step: int, end_step: int, time: float, last_good_state: Any,
                 records: Any, created: float, kinetic_end: float, kinetic_start: float,
                 replica: int | None = None):
        where = "" if replica is None else f" (replica {replica})"
        super().__init__(step, time, last_good_state, records, message=(
            f"the run created energy between steps {step} and {end_step}{where}: the total "
            f"energy grew by {created:.4g} beyond the work of the body forces and the books' "
            f"losses (kinetic energy {kinetic_start:.4g} -> {kinetic_end:.4g}), an instability "
            "too slow for the per-step check. Reduce the time step (wetjax.stability), or start "
            f"closer to equilibrium; the state at step {step} is attached as .last_good_state."))
        self.end_step = end_step
        self.created = created


class LostBridgeError(WetjaxError, RuntimeError):
    """A bridged pair left the neighbour list before its rupture: a disk moved further than the
    list's skin between two rebuild checks (a time step too large for the speeds reached).

    Attributes:
      last_good_state: the state at the start of the chunk in which it happened.
      records: observables recorded up to then (host numpy arrays).
    """

    def __init__(self, message: str, last_good_state: Any = None, records: Any = None):
        super().__init__(message)
        self.last_good_state = last_good_state
        self.records = records


class RunFailedError(WetjaxError, RuntimeError):
    """A job's run stopped (instability, a lost bridge); what it had is on disk. The message is
    one line: the cause, the step and time, and where the last good state and records are."""

    def __init__(self, message: str, step: int, time: float, last_good_path: str):
        super().__init__(message)
        self.step, self.time, self.last_good_path = step, time, last_good_path
