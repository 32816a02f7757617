"""Benchmarks: each module has add_arguments(parser) and run(args) -> dict (see cli/bench_cmd.py)."""
