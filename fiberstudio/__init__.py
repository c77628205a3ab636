"""Fiber Studio: dense hardcore systems of bending fibers (Altendorf & Jeulin 2011)."""

__version__ = "0.1.0"
