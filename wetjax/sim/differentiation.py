"""How a compiled run is built for differentiation: one small option object instead of flags.

The host loop (``wetjax.run``) runs the fast forward path; ``simulate`` builds the path
``jax.grad`` and ``jax.jvp`` go through, chosen by a :class:`Differentiation`:

- ``REVERSE`` (the default of ``simulate``): scans of steps, chunks rematerialised
  (``jax.checkpoint``: reverse mode stores one state per record), the pair forces' hand-written
  reverse rule (:mod:`wetjax.sim.pair_adjoint`: same values, faster gradients;
  benchmarks/gradient_cost.py) and the Gear stack carried as five arrays;
- ``FORWARD``: the same steps under plain autodiff (every step rematerialised), which forward
  mode (``jax.jvp``, ``jax.jacfwd``) needs: a ``custom_vjp`` has no forward rule.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Differentiation:
    """``pair_rule``: the pair forces carry the reverse-mode rule of
    :mod:`wetjax.sim.pair_adjoint` (reverse mode only); False: plain autodiff (forward mode
    possible)."""

    pair_rule: bool = True


REVERSE = Differentiation(pair_rule=True)
FORWARD = Differentiation(pair_rule=False)
