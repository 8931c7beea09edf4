"""The benchmarks' percentile is the standard library's (statistics.quantiles, inclusive)."""

from __future__ import annotations

import random
import statistics
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from common import percentile


@pytest.mark.parametrize("n", [2, 3, 10, 100, 101, 997])
def test_percentile_matches_statistics_quantiles(n: int) -> None:
    values = [random.Random(n).uniform(0, 100) for _ in range(n)]
    cuts = statistics.quantiles(values, n=100, method="inclusive")
    for k in (1, 50, 90, 99):
        assert percentile(values, k / 100) == pytest.approx(cuts[k - 1])
    assert percentile(values, 0.0) == min(values) and percentile(values, 1.0) == max(values)


def test_p99_of_100_samples_is_not_the_maximum_and_p50_is_the_middle() -> None:
    values = list(range(1, 101))
    assert percentile(values, 0.5) == 50.5
    assert 99 < percentile(values, 0.99) < 100


def test_run_all_names_every_benchmark() -> None:
    import run_all

    listed = {script for script, _, _ in run_all.BENCHMARKS}
    present = {p.name for p in (Path(__file__).resolve().parents[1] / "bench").glob("bench_*.py")}
    assert listed == present
