"""Every benchmark module imports: `make bench` runs them all, and nothing else would notice that a
refactor moved what one imports (bench_stream_load imported an emulator helper the tests had lost)."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

pytestmark = [pytest.mark.unit]

BENCHMARKS = sorted(p.stem for p in (Path(__file__).resolve().parents[2] / "benchmarks").glob("bench_*.py"))


def test_there_are_benchmarks_to_import() -> None:
    assert "bench_stream_load" in BENCHMARKS


@pytest.mark.parametrize("name", BENCHMARKS)
def test_the_benchmark_module_imports(name: str) -> None:
    module = importlib.import_module(f"benchmarks.{name}")
    assert callable(getattr(module, "main", None)), f"benchmarks/{name}.py has no main()"
