"""Benchmarks behind ``dispose bench`` (top layer: may use every other layer).

Each function returns a list of plain dict rows (JSON-ready) and never asserts a
target: targets are reported next to the measured numbers in docs/benchmarks.md.
"""
