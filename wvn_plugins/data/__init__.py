"""Layer 1, data in and out: recordings (reader, writer, format), live sources, bag conversion, the simulator.

Imports only the core (docs/architecture.md).
"""
