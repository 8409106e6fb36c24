"""Layer 4, the runtimes: replay, live, study, predict, demo.

Imports every layer below (docs/architecture.md).
"""
