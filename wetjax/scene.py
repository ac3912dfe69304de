"""Scenes: static, declarative descriptions of what a simulation contains.

A scene names the boundary, the repulsion law, the bridge law (None: dry), whether drag and
viscoelastic damping act, the body forces, the integrator, the floating point type, and the
observables to record. It is hashable and is a static argument of every compiled function, so
the step is assembled from exactly these parts: a dry scene carries no bridge code, a periodic
box no wall code, a run that records no stress computes none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from . import forces
from .boundaries import Channel, PeriodicBox
from .errors import InvalidInputError
from .integrators import INTEGRATORS


@dataclass(frozen=True)
class Scene:
    """What a simulation contains (all static).

    Attributes:
      boundary: a :class:`PeriodicBox` or :class:`Channel`.
      repulsion: a repulsion law or its name ("nonlinear_spring", "linear_spring", "hertz",
        "schulz", "lennard_jones").
      bridges: a bridge law, its name ("minimal", "minimal_smooth", "soulie"), or None (dry).
      damping: viscoelastic normal damping of eq. 4.3 on overlapping pairs.
      drag: background drag of eq. 1.5.
      body_forces: tuple of body forces or names ("gravity", "cosine_drive").
      integrator: "gear5" (default) or "verlet".
      dtype: "float64" (accuracy) or "float32" (speed).
      record: names of observables recorded by the runner (see ``wetjax.observables.OBSERVABLES``).
      profile_axis: axis along which profiles are binned (bins of one mean diameter).
    """

    boundary: PeriodicBox | Channel
    repulsion: forces.RepulsionLaw | str = "nonlinear_spring"
    bridges: forces.BridgeLaw | str | None = None
    damping: bool = False
    drag: bool = False
    body_forces: tuple = field(default_factory=tuple)
    integrator: str = "gear5"
    dtype: str = "float64"
    record: tuple[str, ...] = field(default_factory=tuple)
    profile_axis: int = 1

    def __post_init__(self):
        if not isinstance(self.boundary, PeriodicBox | Channel):
            raise InvalidInputError(
                f"boundary must be a PeriodicBox or Channel, got {type(self.boundary).__name__}"
            )
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("repulsion", forces.repulsion_law(self.repulsion))
        set_("bridges", forces.bridge_law(self.bridges))
        body = self.body_forces
        if isinstance(body, str | forces.TiltedGravity | forces.CosineDrive):
            body = (body,)
        set_("body_forces", tuple(forces.body_force(b) for b in body))
        if self.integrator not in INTEGRATORS:
            raise InvalidInputError(
                f"unknown integrator {self.integrator!r}; choose from {INTEGRATORS}"
            )
        if self.dtype not in ("float64", "float32"):
            raise InvalidInputError(f"dtype must be 'float64' or 'float32', got {self.dtype!r}")
        record = (self.record,) if isinstance(self.record, str) else tuple(self.record)
        from .observables import OBSERVABLES, WET_ONLY

        unknown = [name for name in record if name not in OBSERVABLES]
        if unknown:
            raise InvalidInputError(
                f"unknown observable(s) {unknown}; choose from {sorted(OBSERVABLES)}"
            )
        dry_bad = [name for name in record if name in WET_ONLY and self.bridges is None]
        if dry_bad:
            raise InvalidInputError(f"observable(s) {dry_bad} need a wet scene (bridges is None)")
        if self.profile_axis not in (0, 1):
            raise InvalidInputError("profile_axis must be 0 (bins along x) or 1 (along y)")
        set_("record", record)

    @property
    def wet(self) -> bool:
        return self.bridges is not None

    def with_(self, **changes) -> Scene:
        """A copy with some fields changed."""
        from dataclasses import replace

        return replace(self, **changes)
