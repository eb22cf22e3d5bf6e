"""`make bench`: every `bench_*.py` module here has `main() -> None` that prints its figures."""
