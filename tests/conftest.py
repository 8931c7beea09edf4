"""Shared fixtures and Hypothesis profiles."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile("ci", max_examples=40, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=20, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
# Test helpers (the emulated pigpiod) import as top-level modules.
sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[int]:
    """A real mosquitto on a free loopback port (stopped after the test); yields the port."""
    from mosquitto import mosquitto

    with mosquitto(tmp_path) as port:
        yield port
