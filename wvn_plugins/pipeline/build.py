"""Building the stages of a validated config, and running one frame through them.

`build_pipeline` is the only place plugins are constructed: by registered name, from
the config, never from an import path. Both runtimes and `wvn predict` use it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..config import Config
from ..core.errors import CheckpointError, ConfigError, PluginError, WvnError
from ..core.images import Box, whole
from ..core.threads import torch_threads
from ..plugin.boundary import check_attributes, check_prediction, guarded, plugin_label
from ..core.cache import FeatureCache
from .features import Extraction, FeatureExtractor
from ..plugin.interfaces import Backbone, Context, InferenceMode, Observer, Score, Subsampler
from ..plugin.observers import Observers
from ..core.model import TraversabilityModel
from ..plugin.registry import PluginInfo, PluginRegistry, get_registry
from ..core.types import Prediction


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"runtime.device = '{name}' but CUDA is not available here; use 'auto' or 'cpu'")
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(f"runtime.device = '{name}' but MPS is not available here; use 'auto' or 'cpu'")
    return device


@dataclass
class Pipeline:
    """The per-frame stages of one config: feature extraction and inference."""

    config: Config
    device: torch.device
    backbone: Backbone
    subsampler: Subsampler
    inference: InferenceMode
    extractor: FeatureExtractor
    registry: PluginRegistry

    def new_score(self) -> Score:
        return build_plugin(self.registry, "score", self.config, self.device)

    def predict(self, model: TraversabilityModel, extraction: Extraction, size: tuple[int, int]) -> Prediction:
        """Inference on an extracted frame; the result is checked at the plugin's boundary.

        With ``image_resize: crop`` the inference mode predicts the region the backbone saw;
        the border it never saw gets traversability 0 and confidence 0 (unknown, so nothing
        there reads as traversable at any threshold).
        """
        label = plugin_label("inference", self.inference)
        region = extraction.region or whole(size)
        seen = region.shape
        # Inference is many small ops (pixel mode: a few per band of rows), and with
        # OMP_WAIT_POLICY=PASSIVE every op on two threads wakes the second, which costs
        # more than the second thread brings (README, "Performance", has the measurement).
        threads = 1 if self.device.type == "cpu" else torch.get_num_threads()
        with torch.inference_mode(), torch_threads(threads):
            prediction = guarded(label, self.inference.predict)(model, extraction.features, extraction.segments, seen)
        check_prediction(label, prediction, seen)
        return prediction if seen == tuple(size) else outside_unknown(prediction, region, size)

    def check_feature_size(self, dim: int, what: str) -> None:
        """Refuse a network trained on features of size `dim` when this pipeline's backbone gives another E:
        said at load, with both sizes, instead of a matrix product failing on the first frame. `what`
        names the file: "model 'PATH'", "checkpoint 'PATH'"."""
        if dim == self.backbone.dim:
            return
        raise CheckpointError(
            f"{what} takes features of size E={dim}, but {plugin_label('backbone', self.backbone)} with the "
            f"config saved in it gives E={self.backbone.dim}: the network and the backbone that trained it "
            "go together. Use the backbone plugin (name, params, version) it was trained with, or train anew "
            "with this one (`wvn run`).")

    def close(self) -> None:
        self.extractor.close()


def build_pipeline(config: Config, registry: PluginRegistry | None = None, *, parallel: bool | None = None,
                   cache: FeatureCache | None = None) -> Pipeline:
    """`parallel`: run a subsampler that needs no features beside the backbone (see `FeatureExtractor`);
    `cache`: the feature cache the extractor reads and fills."""
    registry = registry or get_registry()
    device = resolve_device(config.runtime.device)
    if config.runtime.threads:
        torch.set_num_threads(config.runtime.threads)
    backbone = build_plugin(registry, "backbone", config, device)
    subsampler = build_plugin(registry, "subsampler", config, device)
    inference = build_plugin(registry, "inference", config, device)
    height, width = config.image_size
    extractor = FeatureExtractor(backbone, subsampler, (height, width), parallel, config.image_resize, cache)
    return Pipeline(config, device, backbone, subsampler, inference, extractor, registry)


def outside_unknown(prediction: Prediction, region: Box, size: tuple[int, int]) -> Prediction:
    """A prediction of `region` placed in an image of `size`: traversability and confidence 0 elsewhere."""
    maps = []
    for seen in (prediction.traversability, prediction.confidence):
        full = np.zeros(tuple(size), np.float32)
        region.of(full)[:] = seen
        maps.append(full)
    return Prediction(traversability=maps[0], confidence=maps[1])


def build_plugin(registry: PluginRegistry, slot: str, config: Config, device: torch.device):
    return construct(registry.get(slot, getattr(config, slot).name), config, device)


def construct(info: PluginInfo, config: Config, device: torch.device):
    """Build a looked-up plugin with the config's params for its slot (also where no registry is loaded)."""
    slot = info.slot
    try:
        plugin = info.build(getattr(config, slot).params, Context(device=device, seed=config.learning.seed,
                                                                    origin=info.origin))
    except WvnError:
        raise
    except Exception as exc:  # a plugin's own bug: name it and its distribution
        raise PluginError(f"{slot} '{info.name}' ({info.origin}) failed to start: {type(exc).__name__}: {exc}") from exc
    check_attributes(plugin_label(slot, plugin), plugin)
    return plugin


def build_observers(config: Config, registry: PluginRegistry | None = None) -> Observers:
    """The observers of a run: each `Observer` class its config enables (or that is `enabled_by_default` and not
    named there), built with its params; the module observers but those the config turns off. An observer
    that cannot be built (its extra is not installed) stops the run before it starts, naming it."""
    registry = registry or get_registry()
    built: list[Observer] = []
    for name, info in sorted(registry.plugins["observer"].items()):
        entry = config.observers.get(name)
        cls = info.cls
        assert issubclass(cls, Observer)  # the registry checked it (`_check_class`)
        if not (entry.enabled if entry is not None else cls.enabled_by_default):
            continue
        try:
            observer = cls(cls.Params(**(entry.params if entry is not None else {})),
                           Context(seed=config.learning.seed, origin=info.origin))
        except WvnError:
            raise
        except Exception as exc:  # a plugin's own bug: name it and its distribution
            raise PluginError(f"observer '{name}' ({info.origin}) failed to start: {type(exc).__name__}: {exc}") from exc
        built.append(observer)
    off = frozenset(module.plugin_name for name, module in registry.module_observers.items()
                    if name in config.observers and not config.observers[name].enabled)
    return Observers(registry, built, off)
