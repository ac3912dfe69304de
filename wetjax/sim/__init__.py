"""Layer 2, the simulation: state and its layouts, neighbour lists, force evaluation, the step
and its compiled loops, the runner (the one host loop), observables, recording and sharding.
Imports only ``wetjax.model`` and ``wetjax.errors``."""
