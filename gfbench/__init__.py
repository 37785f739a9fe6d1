"""gfbench: the bench's orchestration: command line, bus, recorder, scoring and review.

Frames, names and units follow the conventions stated in the `nav` package docstring.
"""
import nav  # noqa: F401 (first: it sets up the process's numerics before numpy loads)
