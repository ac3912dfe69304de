"""Scenes: static, declarative descriptions of what a simulation contains.

A scene names the boundary, the repulsion law, the bridge law (None: dry), whether drag and
viscoelastic damping act, the body forces, the integrator and the floating point type: physics
only (what a run records is a :class:`wetjax.Record` passed beside it). It is hashable and is a
static argument of every compiled function, so the step is assembled from exactly these parts: a
dry scene carries no bridge code, a periodic box no wall code.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from ..errors import InvalidInputError
from . import forces, integrators
from .boundaries import Boundary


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
      integrator: an integrator of :mod:`wetjax.model.integrators` or its name: "gear5"
        (default) or "verlet".
      dtype: "float64" (accuracy; needs ``jax_enable_x64``), "float32" (speed) or "mixed"
        (a float64 state whose pair laws run in float32 on float64 differences, each disk's
        force converted back to float64: float64's long-time positions at most of float32's
        speed; needs
        ``jax_enable_x64``; gradients through the hand-written reverse mode stay float64).
    """

    boundary: Boundary
    repulsion: forces.RepulsionLaw | str = "nonlinear_spring"
    bridges: forces.BridgeLaw | str | None = None
    damping: bool = False
    drag: bool = False
    body_forces: tuple = field(default_factory=tuple)
    integrator: integrators.Integrator | str = "gear5"
    dtype: str = "float64"

    def __post_init__(self):
        if not isinstance(self.boundary, Boundary):
            raise InvalidInputError(
                "boundary must be a wetjax Boundary (PeriodicBox, Channel or a subclass of your "
                f"own), got {type(self.boundary).__name__}"
            )
        for flag in ("damping", "drag"):
            if not isinstance(getattr(self, flag), bool):
                raise InvalidInputError(f"Scene.{flag} must be True or False, got "
                                        f"{getattr(self, flag)!r}")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("repulsion", forces.repulsion_law(self.repulsion))
        set_("bridges", forces.bridge_law(self.bridges))
        body = self.body_forces
        if isinstance(body, str | forces.BodyForce):
            body = (body,)
        set_("body_forces", tuple(forces.body_force(b) for b in body))
        set_("integrator", integrators.integrator(self.integrator))
        check_dtype(self.dtype)

    @property
    def state_dtype(self) -> str:
        """The floating point type of the state: "float64" for "float64" and "mixed"."""
        return "float32" if self.dtype == "float32" else "float64"

    @property
    def wet(self) -> bool:
        return self.bridges is not None

    def with_(self, **changes) -> Scene:
        """A copy with some fields changed."""
        return replace(self, **changes)


DTYPES = ("float64", "float32", "mixed")


def check_dtype(dtype) -> None:
    """Raise unless ``dtype`` names a floating point type a scene can run in."""
    if dtype not in DTYPES:
        raise InvalidInputError(f"dtype must be 'float64', 'float32' or 'mixed', got {dtype!r}")
