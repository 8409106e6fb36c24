"""Layer 1, the plugin contract: slot interfaces, hook specs, the registry, weight files.

Imports only the core (docs/architecture.md).
"""
