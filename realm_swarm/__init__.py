"""realm-swarm: real-time line-of-sight maintenance for multi-robot teams.

The math core (``visibility``, ``weights``, ``edges``, ``connectivity``, ``frames``) is
pure numpy/scipy: arrays in, arrays out, no I/O, no clock, no globals.
"""

__version__ = "0.1.0"
