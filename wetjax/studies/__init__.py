"""Layer 4, studies built on the simulation: configurations, preparation protocols, the pile
theory of chapter 2, yield thresholds, quasi-static thresholds, the accuracy measurements and
the demo. Imports only ``wetjax.sim``, ``wetjax.model`` and ``wetjax.errors``."""
