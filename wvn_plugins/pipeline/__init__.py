"""Layer 3, the per-frame stages: feature extraction and building the stages of a config.

Imports the core, the plugin contract and the config (docs/architecture.md).
"""

from .build import Pipeline, build_pipeline, build_plugin, construct, resolve_device  # the names of wvn_plugins.pipeline 0.1.0

__all__ = ["Pipeline", "build_pipeline", "build_plugin", "construct", "resolve_device"]
