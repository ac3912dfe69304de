"""The chapter-3 experiment (experiments/chapter3.py) in rooms: common ground, analysis, and one
module per group of parts, each part a function ``part(args, settings, pile)`` writing its
JSON; chapter3.py dispatches them through its registry ``PARTS``."""
