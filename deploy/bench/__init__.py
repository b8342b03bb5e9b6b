"""Benchmarks: `handarm bench NAME` measures; no test asserts a timing."""
