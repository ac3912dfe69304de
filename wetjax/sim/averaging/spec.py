"""The :class:`Average` specification a run is given (quantities, sampling, windows, blocks,
bins, histograms, autocorrelation, user functions), validated on the host before anything
compiles."""

from __future__ import annotations

from dataclasses import dataclass

from ...errors import InvalidInputError
from ...model.scene import Scene
from .. import observables
from .sampling import (
    HISTOGRAM_QUANTITIES,
    NEEDS_X_BINS,
    PROFILES,
    QUANTITIES,
    Autocorrelation,
    Bins,
    Histogram,
    _positive_int,
)


@dataclass(frozen=True)
class Average:
    """Time averages of a run, passed beside the scene: ``quantities`` (keys of
    ``QUANTITIES``) sampled every ``sample_every`` steps, averaged over windows of ``window``
    steps split into ``blocks`` blocks (the standard error of a window's mean is the standard
    deviation of its block means over sqrt(blocks)). ``bins``: the profile bins; ``histograms``:
    :class:`Histogram` distributions; ``autocorrelation``: an :class:`Autocorrelation`."""

    quantities: tuple[str, ...] = ()
    sample_every: int = 10
    window: int = 10_000
    blocks: int = 10
    bins: Bins = Bins()
    histograms: tuple[Histogram, ...] = ()
    autocorrelation: Autocorrelation | None = None
    functions: tuple = ()

    def __post_init__(self):
        names = (self.quantities,) if isinstance(self.quantities, str) else tuple(self.quantities)
        unknown = [n for n in names if n not in QUANTITIES]
        if unknown:
            raise InvalidInputError(f"Average: unknown quantity(ies) {unknown}; choose from "
                                    f"{sorted(QUANTITIES)}")
        if len(set(names)) != len(names):
            raise InvalidInputError(f"Average: a quantity is named twice in {names}")
        object.__setattr__(self, "quantities", names)
        object.__setattr__(self, "functions", observables.user_observables(
            self.functions, set(QUANTITIES) | set(names), "Average"))
        se = _positive_int(self.sample_every, "Average.sample_every")
        window = _positive_int(self.window, "Average.window")
        if isinstance(self.blocks, bool) or not isinstance(self.blocks, int) or self.blocks < 2:
            raise InvalidInputError(f"Average.blocks must be an integer >= 2 (the standard error "
                                    f"needs two blocks), got {self.blocks!r}")
        if window % (se * self.blocks):
            raise InvalidInputError(
                f"Average.window ({window} steps) must be a whole number of blocks of whole "
                f"samples: a multiple of blocks x sample_every = {self.blocks * se}")
        if not isinstance(self.bins, Bins):
            raise InvalidInputError("Average.bins must be a wetjax.Bins")
        hist = (self.histograms,) if isinstance(self.histograms, Histogram) else tuple(
            self.histograms)
        if not all(isinstance(h, Histogram) for h in hist):
            raise InvalidInputError("Average.histograms must be wetjax.Histogram objects")
        if len({h.quantity for h in hist}) != len(hist):
            raise InvalidInputError("Average.histograms: a quantity is histogrammed twice")
        object.__setattr__(self, "histograms", hist)
        if self.autocorrelation is not None and not isinstance(self.autocorrelation,
                                                               Autocorrelation):
            raise InvalidInputError("Average.autocorrelation must be a wetjax.Autocorrelation")
        if not (names or hist or self.autocorrelation or self.functions):
            raise InvalidInputError("Average: name at least one quantity, function, histogram "
                                    "or autocorrelation")

    @property
    def direct(self) -> list[str]:
        """The names averaged directly (mean, error and sample standard deviation)."""
        return ([n for n in self.quantities if QUANTITIES[n].direct]
                + [f.name for f in self.functions])

    @property
    def samples_per_block(self) -> int:
        return self.window // self.blocks // self.sample_every

    @property
    def names(self) -> list[str]:
        out = (list(self.quantities) + [f.name for f in self.functions]
               + [h.name for h in self.histograms])
        if self.autocorrelation is not None:
            out.append(self.autocorrelation.name)
        return out

    def check(self, scene: Scene, steps: int | None = None) -> None:
        """Raise where the average does not fit the scene (or a run of ``steps`` steps)."""
        wet = scene.bridges is not None
        need_wet = [n for n in self.quantities if QUANTITIES[n].wet_only]
        need_wet += [f.name for f in self.functions if f.wet_only]
        need_wet += [h.name for h in self.histograms if HISTOGRAM_QUANTITIES[h.quantity][1]]
        if self.autocorrelation is not None and self.autocorrelation.quantity == "bridges":
            need_wet.append(self.autocorrelation.name)
        if need_wet and not wet:
            raise InvalidInputError(f"Average: {need_wet} need a wet scene (bridges is None)")
        if any(n in PROFILES for n in self.quantities) or any(
                h.quantity in ("bridges_vs_area_fraction", "strongest_force_position")
                for h in self.histograms):
            self.bins.length(scene.boundary)  # raises for an axis without a length
        if "wall_pressure" in self.quantities and scene.boundary.top_wall is None:
            raise InvalidInputError("Average: wall_pressure needs a channel with a top wall")
        if "wall_pressure" in self.quantities and scene.boundary.reflects:
            raise InvalidInputError(
                "Average: wall_pressure reads the soft wall's force; a kinematic wall "
                f"({scene.boundary.wall!r}) exerts none: read S_yy of profile_stress at the top")
        if "floor_force" in self.quantities and scene.boundary.periodic_y:
            raise InvalidInputError("Average: floor_force needs a boundary open in y (a "
                                    "channel on a floor of immobile disks)")
        if any(n in NEEDS_X_BINS for n in self.quantities) and self.bins.axis != 0:
            raise InvalidInputError("Average: delta_vy (eq. 4.2) compares x-bins: use "
                                    "Bins(axis=0)")
        if steps is not None and steps < self.window:
            raise InvalidInputError(f"Average.window ({self.window} steps) is longer than the run "
                                    f"({steps} steps): no window would finish")

    def context(self, scene: Scene) -> dict:
        box = scene.boundary
        ctx = {"area": box.area, "bins": self.bins}
        try:
            ctx.update(bin_area=self.bins.bin_area(box), bin_width=self.bins.bin_width(box),
                       periodic=self.bins.periodic(box), centers=self.bins.centers(box))
        except InvalidInputError:
            pass
        return ctx
