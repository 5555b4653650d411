"""Experiments: the CLI (`python -m experiments.run`), reward check, plots and benchmarks."""
