"""MocapSearch: find similar motions in a motion-capture library."""

__version__ = "0.1.0"
