"""uvmsd: two-time-scale active damping control daemon for underwater vehicle-manipulators."""

__version__ = "0.1.0"
