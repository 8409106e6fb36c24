"""Layer 1, reporting: scores against labels, pictures.

Imports only the core (docs/architecture.md).
"""
