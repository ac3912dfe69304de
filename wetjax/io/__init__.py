"""Layer 3, file formats: trajectory and averages files (H5MD, extended XYZ), checkpoints,
result files that refuse to replace another run's, and pictures. Imports only model and sim;
the jobs that use them (scene files, runs) are in :mod:`wetjax.jobs`."""
