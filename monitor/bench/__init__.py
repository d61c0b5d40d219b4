"""Benchmarks: commands that report speed as ratios against a baseline measured in the same run."""
