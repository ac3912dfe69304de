"""Time averages accumulated inside the compiled loop: the measurement layer of the driven steady
states of chapters 3 and 4.

An :class:`Average` is passed to a run beside the scene, like a
:class:`~wetjax.sim.recording.Record` (diffrax's ``SaveAt`` beside the problem). Every
``sample_every`` steps the run samples its quantities on the device and adds them to per-block
sums; a window of ``window`` steps is ``blocks`` blocks, and each finished window gives one
average with the standard error of the mean from its block averages (and, for directly averaged
quantities, the standard deviation of the samples). Sums live on the device for one chunk and on
the host for the open blocks only, so memory does not grow with the run length.

Conventions (thesis section 1.2.5, chapter 4):

* Profiles bin disk centres in bins of ``Bins.width`` (one mean diameter by default) along
  ``Bins.axis`` starting at ``Bins.origin`` (``centered=True`` centres bin 0 on the origin, as
  eq. 4.2 needs at x = 0). Only mobile disks are binned.
* Ratios are ratios of time averages: the velocity profile of a window is
  ``<sum m v> / <sum m>`` per bin, not the time average of instantaneous bin means (those are
  biased in sparse bins). The granular temperature and the kinetic stress are taken relative to
  the window's local mean flow (eq. 1.3): ``T = [<sum m v^2/2> - |<sum m v>|^2 / (2 <sum m>)] /
  <n>`` per disk, ``sigma^k_ab = [<sum m v_a v_b> - <sum m v_a><sum m v_b>/<sum m>] / A_bin``.
* ``subtract_drift``: velocities are taken relative to the instantaneous centre-of-mass velocity
  of the mobile disks (a disordered solid drifts as a whole under b = 0).
* Rates (ruptures, dissipated power) are differences since the previous sample divided by the
  sample interval; the first sample of a run counts from the run's start.
* Pair histograms count each pair once; disk histograms each mobile disk once; values outside
  the range are counted in ``outside`` so that every pair or disk is counted.
"""

from .accumulate import (
                         Averager,
                         Averages,
                         FlatLayout,
                         empty_accumulators,
                         make_sampler,
                         slots_in_chunk,
)
from .sampling import (
                         HISTOGRAM_QUANTITIES,
                         NEEDS_X_BINS,
                         PROFILES,
                         QUANTITIES,
                         Autocorrelation,
                         Bins,
                         Clock,
                         Histogram,
                         Quantity,
                         Sample,
                         clock_of,
                         empty_ring,
                         finish,
                         sample_raw,
)
from .spec import Average

__all__ = ["Autocorrelation", "Average", "Averager", "Averages", "Bins", "Clock", "FlatLayout",
           "HISTOGRAM_QUANTITIES", "Histogram", "NEEDS_X_BINS", "PROFILES", "QUANTITIES",
           "Quantity", "Sample", "clock_of", "empty_accumulators", "empty_ring", "finish",
           "make_sampler", "sample_raw", "slots_in_chunk"]
