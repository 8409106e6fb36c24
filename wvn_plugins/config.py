"""One config, validated on load, before any model is built (DESIGN principle 3).

A config is YAML: one plugin per slot (``name`` + ``params``) and the run parameters of
docs/supervision.md and docs/learning.md. ``extends:`` names a preset from ``presets.yaml`` or another YAML
file (relative to the one that extends it); the extending file overrides any key. When
it names a different plugin for a slot, that slot's params start afresh. Every problem
found is reported at once with the key path, the value, what was expected and, where
known, the file and line that set it.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import ErrorDetails

from .core.errors import ConfigError, PluginError
from .plugin.slots import NAVIGATION_SLOTS
from .plugin.slots import SLOT_NAMES as SLOTS  # not .interfaces: that imports torch, and `wvn presets` needs none

DEVICE = re.compile(r"^(auto|cpu|cuda(:\d+)?|mps)$")
# PyYAML raises these besides YAMLError on bad tagged values: !!float x, !!int x, !!bool x, !!timestamp x
YAML_ERRORS = (yaml.YAMLError, ValueError, LookupError, TypeError, AttributeError)
MAX_CONFIG_BYTES = 1 << 20  # a config (or study) file larger than this is refused unread
MAX_CONFIG_NODES = 100_000  # values a config (or study) may expand to, aliases counted each time they are used


class Section(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)  # .inf, .nan: refused


class SlotConfig(Section):
    name: str = Field(description="registered plugin name (see `wvn plugins`)")
    params: dict[str, Any] = Field(default_factory=dict, description="the plugin's declared parameters")


class ObserverConfig(Section):
    enabled: bool = Field(True, description="run this observer (an Observer class runs only where enabled)")
    params: dict[str, Any] = Field(default_factory=dict, description="the observer's declared parameters")


class SupervisionConfig(Section):
    """Footprint track: the supervision graph (docs/supervision.md)."""

    mode: Literal["distance", "ring"] = Field(
        "distance", description="'distance': window of max_distance (release); 'ring': last n_sup nodes (paper)"
    )
    d_sup: float = Field(0.1, gt=0, description="minimum spacing of footprint nodes, m")
    max_distance: float = Field(3.0, gt=0, description="distance mode: drop nodes farther than this from the newest, m")
    n_sup: int = Field(30, ge=2, description="ring mode: number of nodes kept")
    window: Literal["track", "straight"] = Field(
        "track", description="distance mode: max_distance 'track': along the track; 'straight': in a straight "
        "line from the newest node (release)"
    )
    footprint_tau: Literal["lower", "newer"] = Field(
        "lower", description="a footprint's score: the 'lower' of its two nodes' or the 'newer' node's (release)"
    )


class MissionConfig(Section):
    """Mission graph and reprojection (docs/supervision.md)."""

    d_mis: float = Field(0.2, gt=0, description="camera motion between two mission nodes, m")
    image_max_age: float | None = Field(
        30.0, ge=0, description="free a node's image and compress its maps after this many seconds; null keeps both"
    )
    reprojection_range: float = Field(3.0, gt=0, description="project footprints into nodes within this distance, m")
    spacing: Literal["camera", "base"] = Field(
        "camera", description="d_mis of motion of 'camera': each camera's own; 'base': the base's, one graph for "
        "all cameras (release)"
    )
    reprojection_from: Literal["footprint", "newest_node"] = Field(
        "footprint", description="'footprint': nodes whose camera is within reprojection_range of the footprint; "
        "'newest_node': nodes within reprojection_range of the newest node along the graph, not the newest "
        "itself (release)"
    )


class LearningConfig(Section):
    """Network, losses, confidence, optimiser and threshold (docs/learning.md)."""

    hidden: list[int] = Field([256, 32], min_length=1, description="trunk widths; the last is the bottleneck")
    lr: float = Field(1e-3, gt=0, description="Adam learning rate")
    weight_decay: float = Field(
        0.0, ge=0, le=100, description="decoupled weight decay (AdamW): each step the network's weights shrink by "
        "lr x weight_decay, so a push the batches no longer give fades; 0: plain Adam (paper)"
    )
    w_trav: float = Field(0.03, ge=0, description="weight of the traversability loss")
    w_reco: float = Field(0.5, ge=0, description="weight of the reconstruction loss")
    batch_nodes: int = Field(8, ge=1, description="valid mission nodes sampled per training step")
    min_valid_nodes: int = Field(5, ge=0, description="training starts once more valid nodes than this exist")
    confidence: Literal["gaussian", "linear"] = Field(
        "gaussian", description="'gaussian' (paper) or 'linear' ramp (release)"
    )
    k_sigma: float = Field(2.0, gt=0, description="scale of the confidence's sigma")
    novelty: Literal["reconstruction", "nearest"] = Field(
        "reconstruction", description="what makes a segment unfamiliar: the auto-encoder's reconstruction error "
        "(paper) or the distance to the nearest remembered walked segment"
    )
    memory_size: int = Field(4096, ge=1, le=1_000_000, description="novelty 'nearest': walked segments remembered")
    memory_keep: Literal["uniform", "coverage"] = Field(
        "uniform", description="novelty 'nearest', a full memory: keep a uniform sample of the walked segments, or "
        "'coverage': drop the most redundant one, so that rare terrain stays as well covered as frequent terrain"
    )
    memory_replay: int = Field(
        0, ge=0, le=65536, description="novelty 'nearest': remembered walked segments added to each batch as traversed "
        "ones (their tau when offered), so that terrain walked rarely is trained on as often as the memory holds it"
    )
    novelty_centre: Literal["none", "image"] = Field(
        "none", description="novelty 'nearest': compare segments as they are ('none'), or 'image': each less its "
        "image's mean embedding, so that a change of light common to a whole image is no novelty"
    )
    scale_by_confidence: bool = Field(
        False, description="publish the network's traversability times the confidence, so that unfamiliar ground "
        "scores low whatever the network extrapolates to it; false: the network's score alone (paper)"
    )
    memory_gap: float = Field(
        2.0, ge=0, description="novelty 'nearest': in training, compare with walked segments at least this many s apart"
    )
    confidence_window: int = Field(
        1, ge=1, description="confidence fitted to the traversed segments of this many latest batches; 1: this batch (paper)"
    )
    confidence_quantile: float | None = Field(
        None, gt=0, lt=1, description="confidence 1 up to this quantile of the traversed segments' novelty; null: their mean (paper)"
    )
    untraversed: Literal["weighted", "coverage", "propagate", "nonnegative"] = Field(
        "weighted", description="the loss of untraversed segments: (1 - c) f^2 each (paper); 'coverage': the same "
        "times 1 / the batch's untraversed segments that look alike (novelty 'nearest': within the confidence's "
        "mu), so each look counts about once; 'propagate' (novelty 'nearest'): c (f - tau_nn)^2 + (1 - c) f^2, "
        "pulled towards the tau of the nearest walked memory as far as it looks walked; or 'nonnegative': as "
        "unlabelled ground, a non-negative PU risk with the walked-looking share mean(c) as its prior"
    )
    threshold_rule: Literal["roc", "otsu"] = Field(
        "roc", description="'roc': the cut where the ROC segments' false-positive rate reaches target_fpr (paper); "
        "'otsu': the cut that best splits the scores of every segment of the window in two (Otsu 1979), which "
        "reads no label, so it holds where familiar unwalked ground scores high"
    )
    target_fpr: float = Field(0.15, gt=0, lt=1, description="false-positive rate that sets the threshold ('roc')")
    threshold_tau: float | None = Field(
        None, gt=0, le=1, description="the threshold's ROC counts a walked segment with tau below this as a negative; "
        "null: every walked segment is a positive (paper)"
    )
    threshold_window: int = Field(
        1, ge=1, description="the threshold is over the segments of this many latest batches; 1: this batch alone"
    )
    reduction: Literal["sum", "mean"] = Field(
        "sum", description="'sum' over segments (paper) or 'mean' (release: L_trav over all, L_reco over traversed)"
    )
    train_rate: float = Field(10.0, gt=0, le=1000, description="training steps per second of recording time")
    seed: int = Field(0, ge=0, lt=2**63, description="seed of every random choice (sampling, init, random segments)")

    @field_validator("hidden")
    @classmethod
    def _positive(cls, widths: list[int]) -> list[int]:
        if any(w < 1 or w > 65536 for w in widths):
            raise ValueError("every width must be >= 1 and <= 65536")
        return widths

    @model_validator(mode="after")
    def _settings_fit_together(self) -> LearningConfig:
        if self.lr * self.weight_decay >= 0.5:
            raise ValueError(f"weight_decay {self.weight_decay:g} with lr {self.lr:g} would shrink the weights by "
                             f"{self.lr * self.weight_decay:.0%} a step; keep lr x weight_decay well below 0.5 "
                             "(e.g. 0.002)")
        if self.threshold_rule == "otsu" and self.threshold_tau is not None:
            raise ValueError(f"threshold_tau {self.threshold_tau:g} with threshold_rule 'otsu' would do nothing: it "
                             "picks the ROC's negatives, and Otsu's cut reads no label; set threshold_tau: null, "
                             "or threshold_rule: roc")
        if self.untraversed in ("coverage", "propagate") and self.novelty != "nearest":
            raise ValueError(f"untraversed {self.untraversed!r} needs novelty 'nearest' (got {self.novelty!r}): it reads "
                             "the remembered walked segments; set novelty: nearest, or untraversed: weighted")
        if self.novelty_centre != "none" and self.novelty != "nearest":
            raise ValueError(f"novelty_centre {self.novelty_centre!r} needs novelty 'nearest' (got {self.novelty!r}): it "
                             "centres the remembered walked segments; set novelty: nearest, or novelty_centre: none")
        return self


class RuntimeConfig(Section):
    """How the pipeline runs; changes neither the method nor, in replay, its result."""

    device: str = Field("auto", description="'auto' (CUDA when available), 'cpu', 'cuda', 'cuda:N' or 'mps'")
    threads: int | None = Field(None, ge=1, le=1024, description="torch threads; null: torch's default")
    infer_every: int = Field(1, ge=1, description="run inference on every k-th frame")
    max_frame_rate: float | None = Field(
        None, gt=0, description="replay: frames the feature process takes per recording second (null: all)"
    )
    weight_sync_period: float = Field(5.0, gt=0, description="seconds between weight hand-overs to inference")
    checkpoint_period: float = Field(60.0, gt=0, description="wall-clock seconds between mission checkpoints")
    on_plugin_error: Literal["skip", "stop"] = Field(
        "skip", description="a plugin raising on a frame: 'skip' the frame (counted) or 'stop' the run"
    )
    overlays: int = Field(6, ge=0, le=1000, description="number of frames written as overlay pictures")
    eval_period: float = Field(
        1.0, gt=0, description="with labels: score a frame against its label every this many recording seconds"
    )
    backbone_batch: int = Field(
        1, ge=1, le=256, description="replay: the backbone extracts this many frames ahead in one batch"
    )

    @field_validator("device")
    @classmethod
    def _device(cls, device: str) -> str:
        if not DEVICE.match(device):
            raise ValueError("expected 'auto', 'cpu', 'cuda', 'cuda:N' or 'mps'")
        return device


class NavigationConfig(Section):
    """The closed loop of `wvn navigate` (docs/navigation.md): the rates and limits of its harness."""

    frame_rate: float = Field(10.0, gt=0, le=100, description="camera frames rendered, mapped and followed per second")
    replan_rate: float = Field(2.0, gt=0, le=100, description="plans per second; the follower tracks the latest")
    goal_tolerance: float = Field(0.5, gt=0, description="a goal is reached within this distance, m")
    give_up_after: float = Field(
        3.0, gt=0, description="s without a path (the planner finds none) before a goal is reported unreachable"
    )
    learn_online: bool = Field(
        False, description="learned baseline: the teach phase's learner keeps training on the robot's own driving "
        "during the autonomous phase (false: the teach phase's model as it is)"
    )


class Config(Section):
    """A whole pipeline: the plugin in each slot and the run parameters."""

    description: str = Field("", description="one line shown by `wvn presets`")
    backbone: SlotConfig
    subsampler: SlotConfig
    score: SlotConfig = Field(default_factory=lambda: SlotConfig(name="traction"))
    inference: SlotConfig = Field(default_factory=lambda: SlotConfig(name="segment"))
    mapper: SlotConfig = Field(default_factory=lambda: SlotConfig(name="local_grid"))
    planner: SlotConfig = Field(default_factory=lambda: SlotConfig(name="astar"))
    follower: SlotConfig = Field(default_factory=lambda: SlotConfig(name="pure_pursuit"))
    image_size: list[int] = Field([224, 224], min_length=2, max_length=2, description="(height, width) the backbone sees")
    image_resize: Literal["squash", "crop"] = Field(
        "squash", description="'squash': the whole image to image_size; 'crop': its centred box of image_size's "
        "aspect ratio (release: shortest side to 224, centre crop; the border gets no prediction)"
    )
    supervision: SupervisionConfig = Field(default_factory=SupervisionConfig)
    mission: MissionConfig = Field(default_factory=MissionConfig)
    learning: LearningConfig = Field(default_factory=LearningConfig)
    runtime: RuntimeConfig = Field(default_factory=RuntimeConfig)
    navigation: NavigationConfig = Field(default_factory=NavigationConfig)
    observers: dict[str, ObserverConfig] = Field(
        default_factory=dict, description="observer name (see `wvn plugins`) -> enabled and params"
    )

    @field_validator("image_size")
    @classmethod
    def _size(cls, size: list[int]) -> list[int]:
        if any(s < 16 or s > 4096 for s in size):
            raise ValueError("each side must be >= 16 and <= 4096 pixels")
        return size

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(), sort_keys=False)


# --- loading -------------------------------------------------------------------------


def presets() -> dict[str, dict]:
    """The named pipelines of presets.yaml."""
    text = resources.files("wvn_plugins").joinpath("presets.yaml").read_text()
    return yaml.safe_load(text)["presets"]


def value_origins(preset: str, config: Config | None = None) -> dict[str, str]:
    """Where each value of a preset comes from (origins.yaml): dotted key -> "paper ...", "release ..." or "project ...".

    `config` is the preset as loaded (with any overrides, which then name no source); the
    keys are its values' dotted paths, params included.
    """
    known = presets()
    if preset not in known:
        raise ConfigError(f"'{preset}' is not a preset; the origins are those of presets: {', '.join(known)}")
    config = config or load_config(preset)
    table = yaml.safe_load(resources.files("wvn_plugins").joinpath("origins.yaml").read_text())
    own = table["presets"].get(preset, {})
    out = {}
    for key in _leaves(config.model_dump()):
        path = key.split(".")
        plugin_key = f"{getattr(config, path[0]).name}.{'.'.join(path[2:])}" if path[1:2] == ["params"] else None
        found = _lookup(own, key) or (plugin_key and _lookup(table["plugins"], plugin_key)) or _lookup(table["defaults"], key)
        out[key] = (found[1] if isinstance(found, list) else found) or "unknown: not in origins.yaml"
    return out


def _leaves(data: dict, prefix: str = "") -> list[str]:
    keys = []
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        keys += _leaves(value, dotted + ".") if isinstance(value, dict) else [dotted]
    return keys


def _lookup(table: dict, key: str):
    """The entry of `key` or of the longest prefix of it (a.b.c, then a.b, then a)."""
    parts = key.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in table:
            return table[".".join(parts[:n])]
    return None


def load_config(source: str | Path | dict, overrides: Sequence[str] = (), registry=None) -> Config:
    """Load a preset name, a YAML file or a dict, apply ``key.path=value`` overrides, validate all."""
    from .plugin.registry import get_registry

    registry = registry or get_registry()
    origins: dict[tuple, str] = {}
    if isinstance(source, dict):
        label, raw = "config", _resolve(copy.deepcopy(source), "config", None, origins, ())
    elif _is_file(source):
        label = str(source)
        raw = _load_file(Path(source), origins, ())
    elif str(source) in presets():
        label = f"preset '{source}'"
        raw = _resolve({"extends": str(source)}, label, None, origins, ())
    else:
        raise ConfigError(
            f"config '{source}' is neither a YAML file nor a preset; presets: {', '.join(presets())}."
        )
    set_params: dict[str, dict] = {}  # slot -> the params given with --set so far
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override '{item}': expected KEY.PATH=VALUE, e.g. learning.lr=0.001")
        keys, parsed = key.strip().split("."), _yaml_value(value, item)
        if len(keys) == 2 and keys[0] in SLOTS and keys[1] == "name":
            _rename_slot(raw, origins, keys[0], parsed, set_params.get(keys[0], {}))
        _set_path(raw, keys, parsed)
        if len(keys) > 2 and keys[0] in SLOTS and keys[1] == "params":
            _set_path(set_params.setdefault(keys[0], {}), keys[2:], parsed)
        origins[tuple(keys)] = f"--set {item}"
    return validate(raw, label, registry, origins)


def _rename_slot(raw: dict, origins: dict, slot: str, name: Any, set_params: dict) -> None:
    """`--set SLOT.name=NAME` naming another plugin: its params start afresh, as with `extends`
    (README: "a new plugin starts its params afresh"), keeping only those given with --set."""
    entry = raw.get(slot)
    old = entry.get("name") if isinstance(entry, dict) else entry
    if old == name:
        return
    raw[slot] = {"name": name, "params": copy.deepcopy(set_params)}
    for path in [p for p in origins if p[:2] == (slot, "params") and not origins[p].startswith("--set ")]:
        del origins[path]


def validate(raw: Any, label: str, registry, origins: dict[tuple, str] | None = None) -> Config:
    """Validate a merged config dict; every problem goes into one `ConfigError`."""
    origins = origins or {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{label}: expected a mapping of keys (backbone:, subsampler:, ...), got {_show(raw)}")
    raw = {k: ({"name": v} if k in SLOTS and isinstance(v, str) else v) for k, v in raw.items()}
    for slot in NAVIGATION_SLOTS:  # `--set planner.params.x=...` on the default planner: it keeps its name
        entry = raw.get(slot)
        if isinstance(entry, dict) and "name" not in entry:
            default = Config.model_fields[slot].get_default(call_default_factory=True)
            raw[slot] = {"name": default.name, **entry}
    problems: list[str] = []
    try:
        config = Config.model_validate(raw)
    except ValidationError as exc:
        problems += [describe(err, Config, origins) for err in exc.errors()]
        config = None
    for slot in SLOTS:
        entry = raw.get(slot)
        if entry is None and slot in NAVIGATION_SLOTS and config is not None:
            entry = {"name": getattr(config, slot).name}  # the default plugin, its params filled in and checked
        if not (isinstance(entry, dict) and isinstance(entry.get("name"), str)):
            continue
        try:
            info = registry.get(slot, entry["name"])
        except PluginError as exc:
            problems.append(f"{slot}.name{_at(origins, (slot, 'name'))}: {exc}")
            continue
        params = entry.get("params") or {}
        if not isinstance(params, dict):
            continue  # already reported by the Config model
        try:
            validated = info.cls.Params.model_validate(params).model_dump()  # keys may be any YAML scalar
        except ValidationError as exc:
            problems += [
                describe(err, info.cls.Params, origins, prefix=(slot, "params"), plugin=info.name)
                for err in exc.errors()
            ]
            continue
        if config is not None:
            getattr(config, slot).params = validated
    problems += _check_observers(raw.get("observers"), config, registry, origins)
    if problems:
        raise problems_error(label, problems)
    assert config is not None  # a Config that failed to validate left its problems above
    return config


def _check_observers(entries: Any, config: Config | None, registry, origins: dict) -> list[str]:
    """Every name under `observers:` is an installed observer, and its params are those it declares."""
    problems: list[str] = []
    if not isinstance(entries, dict):
        return problems  # absent, or already reported by the Config model
    classes, modules = registry.plugins["observer"], registry.module_observers
    for name, entry in entries.items():
        params = entry.get("params") if isinstance(entry, dict) else None
        path = ("observers", str(name))
        where = _at(origins, path) or next((f" ({v})" for k, v in origins.items() if k[:2] == path), "")
        if ("observer", name) in registry.clashes:
            problems.append(f"observers.{name}{where}: {registry.clash_message('observer', name)}")
        elif name in classes:
            if not isinstance(params, (dict, type(None))):
                continue  # reported by the Config model
            info = classes[name]
            try:
                validated = info.cls.Params.model_validate(params or {}).model_dump()
            except ValidationError as exc:
                problems += [describe(err, info.cls.Params, origins, prefix=("observers", str(name), "params"),
                                      plugin=name) for err in exc.errors()]
                continue
            if config is not None:
                config.observers[name].params = validated
        elif name in modules:
            if params:
                problems.append(f"observers.{name}.params{_at(origins, ('observers', str(name), 'params'))} = "
                                f"{_show(params)}: observer '{name}' ({modules[name].origin}) is a module of hooks "
                                "and takes no params; only 'enabled' applies to it.")
        else:
            known = ", ".join(sorted({*classes, *modules})) or "(none installed)"
            problems.append(f"observers.{name}{where}: no observer '{name}' is installed; installed observers: "
                            f"{known} (`wvn plugins` lists them)")
    return problems


def _is_file(source) -> bool:
    s = str(source)
    return Path(s).is_file() or s.endswith((".yaml", ".yml")) or "/" in s


def _load_file(path: Path, origins: dict, chain: tuple) -> dict:
    if path.resolve() in chain:
        raise ConfigError(f"config '{path}': 'extends' forms a cycle: {' -> '.join(map(str, chain + (path,)))}")
    data, file_origins = read_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"config '{path}': expected a mapping of keys at the top, got {_show(data)}")
    return _resolve(data, str(path), path, origins, chain + (path.resolve(),), file_origins)


def read_yaml(path: Path, what: str = "config") -> tuple[Any, dict[tuple, str]]:
    """The plain data of a YAML file, and where each key of its mappings is set ("FILE:LINE").

    Only YAML's safe subset is read (no Python tags); a file over MAX_CONFIG_BYTES, or one
    whose aliases expand past MAX_CONFIG_NODES values, is refused. Every problem is a
    `ConfigError` naming what the file is (`what`: "config", "study") and the file.
    """
    try:
        if path.exists() and not path.is_file():  # a device (/dev/zero), a pipe or a folder
            raise ConfigError(f"{what} '{path}' is not a regular file; expected a YAML file")
        if path.exists() and path.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"{what} '{path}' has {path.stat().st_size} bytes; a {what} has at most "
                              f"{MAX_CONFIG_BYTES} (is it the right file?)")
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{what} '{path}' cannot be read: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        node = yaml.compose(text)
        _check_expansion(node, path, what)  # before anything is built from the nodes
        data = yaml.safe_load(text)
        lines = _key_lines(node)
    except YAML_ERRORS as exc:
        raise ConfigError(f"{what} '{path}' is not valid YAML (safe subset, no Python tags): {exc}") from None
    except RecursionError:
        raise ConfigError(f"{what} '{path}' nests too deeply to be a {what}") from None
    return data, {key: f"{path}:{line}" for key, line in lines.items()}


def _resolve(data: dict, label: str, path: Path | None, origins: dict, chain: tuple, own_origins=None) -> dict:
    base_name = data.pop("extends", None)
    if base_name is None:
        origins.update(own_origins or {})
        return data
    if not isinstance(base_name, str):
        raise ConfigError(f"{label}: extends = {_show(base_name)}: expected a preset name or a YAML path")
    known = presets()
    if base_name in known and not base_name.endswith((".yaml", ".yml")):
        if ("preset", base_name) in chain:
            raise ConfigError(f"{label}: preset '{base_name}' extends itself")
        base = _resolve(copy.deepcopy(known[base_name]), f"preset '{base_name}'", None, origins,
                        chain + (("preset", base_name),))
    elif base_name.endswith((".yaml", ".yml")) or "/" in base_name:
        base_path = (path.parent / base_name) if path is not None else Path(base_name)
        base = _load_file(base_path, origins, chain)
    else:
        raise ConfigError(
            f"{label}: extends = '{base_name}' is not a preset; presets: {', '.join(known)} "
            "(or give a path ending in .yaml)."
        )
    origins.update(own_origins or {})
    return _merge(base, data)


def _merge(base: dict, override: dict) -> dict:
    out = dict(base)
    for key, value in override.items():
        old = out.get(key)
        if key in SLOTS and isinstance(value, str):
            value = {"name": value}
        if key in SLOTS and isinstance(old, dict) and isinstance(value, dict) and value.get("name", old.get("name")) != old.get("name"):
            out[key] = value  # another plugin: the old plugin's params do not apply
        elif isinstance(old, dict) and isinstance(value, dict):
            out[key] = _merge(old, value)
        else:
            out[key] = value
    return out


def _check_expansion(node, path: Path, what: str) -> None:
    """Refuse aliases that refer to themselves or expand to more than MAX_CONFIG_NODES nodes."""
    sizes: dict[int, int] = {}
    open_: set[int] = set()

    def size(n) -> int:
        if id(n) in sizes:
            return sizes[id(n)]
        if id(n) in open_:
            raise ConfigError(f"{what} '{path}' line {n.start_mark.line + 1}: an alias refers to the node "
                              "that contains it (a recursive structure); expected plain data")
        open_.add(id(n))
        children = n.value if isinstance(n, yaml.SequenceNode) else \
            [c for pair in n.value for c in pair] if isinstance(n, yaml.MappingNode) else []
        total = 1 + sum(size(c) for c in children)
        open_.discard(id(n))
        if total > MAX_CONFIG_NODES:
            raise ConfigError(f"{what} '{path}': its aliases expand to more than {MAX_CONFIG_NODES} values "
                              f"(an alias bomb?); expected a {what} of plain keys and values")
        sizes[id(n)] = total
        return total

    if node is not None:
        size(node)


def _key_lines(node, prefix=()) -> dict[tuple, int]:
    lines = {}
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            key = prefix + (key_node.value,)
            lines[key] = key_node.start_mark.line + 1
            lines.update(_key_lines(value_node, key))
    return lines


def _set_path(raw: dict, keys: list[str], value) -> None:
    for key in keys[:-1]:
        if key in SLOTS and isinstance(raw.get(key), str):
            raw[key] = {"name": raw[key]}
        raw = raw.setdefault(key, {})
        if not isinstance(raw, dict):
            raise ConfigError(f"override {'.'.join(keys)}: '{key}' is not a mapping")
    raw[keys[-1]] = value


def _yaml_value(text: str, item: str):
    try:
        return yaml.safe_load(text)
    except YAML_ERRORS:
        raise ConfigError(f"override '{item}': the value is not valid YAML") from None


def _at(origins: dict, path: tuple) -> str:
    for n in range(len(path), 0, -1):
        if path[:n] in origins:
            return f" ({origins[path[:n]]})"
    return ""


def _show(value) -> str:
    return f"{value!r} ({type(value).__name__})"


def problems_error(label: str, problems: list[str]) -> ConfigError:
    """One error for every problem found: "LABEL: PROBLEM" or "LABEL: N problems: (1) ... (2) ..."."""
    if len(problems) == 1:
        return ConfigError(f"{label}: {problems[0]}")
    return ConfigError(f"{label}: {len(problems)} problems: " + " ".join(f"({i}) {p}" for i, p in enumerate(problems, 1)))


def describe(err: ErrorDetails, model: type[BaseModel], origins: dict, prefix: tuple = (), plugin: str | None = None) -> str:
    """One pydantic error of validating `model` as a sentence: the key path (under `prefix`), where it was
    set (`origins`: key path -> "FILE:LINE"), the value, what is wrong and what was expected."""
    loc = tuple(str(p) for p in err["loc"])
    path = prefix + loc
    where = _at(origins, path)
    dotted = ".".join(path)
    kind = err["type"]
    if kind == "extra_forbidden":
        owner = _model_at(model, loc[:-1])
        valid = ", ".join(owner.model_fields) if owner is not None else "?"
        scope = f"plugin '{plugin}'" if plugin and len(loc) == 1 else f"'{'.'.join(prefix + loc[:-1]) or 'the top level'}'"
        return f"unknown key '{dotted}'{where}; valid keys of {scope}: {valid}."
    field = _field_at(model, loc)
    about = f" ({field.description})" if field is not None and field.description else ""
    if kind == "missing":
        return f"missing key '{dotted}'{where}; it is required{about}."
    expected = f"; expected {_type_name(field.annotation)}{about}" if field is not None else ""
    return f"{dotted}{where} = {_show(err.get('input'))}: {err['msg'][0].lower() + err['msg'][1:]}{expected}."


def _model_at(model: type[BaseModel], loc: tuple):
    for key in loc:
        field = model.model_fields.get(key)
        if field is None or not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)):
            return None
        model = field.annotation
    return model


def _field_at(model: type[BaseModel], loc: tuple):
    owner = _model_at(model, loc[:-1]) if loc else None
    if owner is None:
        # the error may sit inside a list or union member: fall back to the first key
        return model.model_fields.get(loc[0]) if loc else None
    return owner.model_fields.get(loc[-1])


def _type_name(annotation) -> str:
    annotation = _unconstrained(annotation)
    text = getattr(annotation, "__name__", None) if isinstance(annotation, type) else None
    return text or str(annotation).replace("typing.", "")


def _unconstrained(annotation):
    """The annotation without pydantic's Annotated constraints: list[Annotated[int, Ge]] -> list[int]."""
    if get_origin(annotation) is Annotated:
        return _unconstrained(get_args(annotation)[0])
    origin, args = get_origin(annotation), get_args(annotation)
    if origin in (list, dict, set, tuple) and args:
        return origin[tuple(_unconstrained(a) for a in args)]
    return annotation
