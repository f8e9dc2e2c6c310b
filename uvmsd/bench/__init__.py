"""Benchmarks (`uvmsd bench ...`): medians and p99 against a baseline measured in the same run."""
