"""Layer 0, the core: errors, data types, geometry, pooling, the model and checkpoint files.

Imports nothing else of wvn_plugins (docs/architecture.md).
"""
