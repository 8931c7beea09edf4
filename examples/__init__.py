"""Example course and runtime configuration; shipped in the wheel as ``gridcourier.examples``."""
