"""Benchmarks: `python -m experiments.benchmarks.bench` (`make bench`) and the encoder's against PyTorch."""
