"""Layer 5, jobs: scene files (parse, validate, write back) and running them (stages, sweeps,
outputs, checkpoints, resume) -- the orchestration above the studies, on the file formats of
:mod:`wetjax.io`."""
