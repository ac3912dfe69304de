"""Layer 1, the physics: boundaries, force laws, the bridge rule, parameters, disks, the scene,
the integrators and the time-step guard (thesis chapter 1). Imports only ``wetjax.errors``."""
