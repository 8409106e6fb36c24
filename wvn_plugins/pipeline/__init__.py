"""Layer 3, the per-frame stages: feature extraction and building the stages of a config.

Imports the core, the plugin contract and the config (docs/architecture.md).
"""
