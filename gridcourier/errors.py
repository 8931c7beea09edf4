"""The exception tree shared by every gridcourier package (stdlib only)."""

from __future__ import annotations


class GridcourierError(Exception):
    """Base of every error gridcourier raises on purpose; its message is one line for a user."""


class CourseError(GridcourierError, ValueError):
    """A course is malformed, out of limits or unsolvable."""


class PlanError(GridcourierError, ValueError):
    """A plan or other wire message is malformed or does not fit its course."""


class ModelError(GridcourierError, ValueError):
    """A saved model is missing, corrupt or made for another course."""


class ConfigError(GridcourierError, ValueError):
    """A configuration value is missing or out of range."""


class MissingDependencyError(GridcourierError, ImportError):
    """An optional dependency (torch, textual, numpy, pigpio) is not installed."""


class NetworkError(GridcourierError, ConnectionError):
    """A broker or server could not be reached, or refused what was sent (not bad input)."""


class FleetError(GridcourierError, ValueError):
    """A fleet problem (map, scenario, robots file) is malformed or does not fit its map."""


class MapError(CourseError):
    """A floor-plan file (map YAML, PGM or PNG image, places file) is malformed or out of limits."""
