"""Layer 3, online learning: supervision and mission graphs, the trainer, the learner.

Imports the core, the plugin contract and the config (docs/architecture.md).
"""
