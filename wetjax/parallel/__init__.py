"""Layer 6, work placement: CPU core affinity and replica ensembles over worker processes.
Imports only the layers below (``cores`` only ``wetjax.errors``: it runs before jax-md)."""
