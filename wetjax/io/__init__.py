"""Layer 4, input and output: scene files, jobs (a scene file run with outputs and
checkpoints), checkpoints, trajectory files and pictures. Imports only the layers below."""
