"""A STUDY.yaml, read and checked before any cell runs (docs/studies.md).

`load_study` checks the keys and their types, the names, every cell's config (through
`load_config`, with the study's overrides and the cell's seed), the recordings and the
held-out folders. The file is read and its problems are worded as a config's are
(`config.read_yaml`, `config.describe`): each names the key, the line that set it, the
value and what was expected.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ...config import describe, load_config, problems_error, read_yaml
from ...core.errors import ConfigError, InputError, RecordingError
from ...data.recording import Recording
from ...report.study import ReportSpec
from .cells import HELDOUT, Cell

NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")  # config and recording names are folder names


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")


class SimSpec(_Strict):
    """A recording `wvn sim` writes on first use into OUT/recordings/NAME (its held-out views beside it)."""

    seed: int = Field(0, ge=0, description="world layout and noise (wvn sim --seed)")
    duration: float = Field(60.0, gt=0, description="seconds of demonstration")
    size: str = Field("320x240", description="image WIDTHxHEIGHT")
    fps: float = Field(10.0, gt=0, description="camera frames per second")
    rate: float = Field(50.0, gt=0, description="states per second, a whole multiple of fps")
    speed: float = Field(1.0, gt=0, description="commanded forward speed, m/s")
    heldout: int = Field(24, ge=0, description="labelled unseen views, used as the recording's held-out set")


class StudySpec(_Strict):
    configs: dict[str, Any] = Field(min_length=1, description="name -> preset name, YAML path or inline config")
    seeds: list[Annotated[int, Field(ge=0)]] = Field(
        [0], min_length=1, description="distinct integers >= 0; each cell sets learning.seed")
    recordings: dict[str, Any] = Field(
        min_length=1, description="name -> recording folder or {sim: {...}}, or a list of folders")
    set: list[str] = Field([], description="KEY.PATH=VALUE overrides applied to every cell")
    heldout: dict[str, str] = Field({}, description="recording name -> folder holding images/ and labels/")
    report: ReportSpec = Field(default_factory=ReportSpec)

    @field_validator("seeds")
    @classmethod
    def _distinct(cls, seeds: list[int]) -> list[int]:
        if len(set(seeds)) < len(seeds):
            raise ValueError("seeds repeat")
        return seeds


@dataclass
class Study:
    path: Path
    out: Path
    spec: StudySpec
    cells: list[Cell]
    recordings: dict[str, Path]
    sims: dict[str, SimSpec]  # recordings to simulate (into OUT/recordings/NAME) where not there yet
    starts: dict[str, float]  # first time of each recording: bootstrap times count from it


def load_study(path: str | Path, out: str | Path | None = None) -> Study:
    """Read and check a STUDY.yaml; `out` defaults to runs/<its stem>."""
    path = Path(path)
    out = Path(out) if out is not None else Path("runs") / path.stem
    data, origins = read_yaml(path, "study")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping with configs:, seeds:, recordings: at the top, "
                          f"got {data!r}")
    if isinstance(data.get("recordings"), list):  # a list of folders: each is named after its folder
        folders = data["recordings"]
        names = [Path(str(f)).name for f in folders]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigError(f"{path}: recordings = {folders!r}: folders named {', '.join(twice)} twice; "
                              "expected distinct folder names, or a mapping of name -> folder")
        data = {**data, "recordings": dict(zip(names, folders))}
    spec = _validated(StudySpec, data, path, origins)
    here = path.parent
    for key in ("configs", "recordings"):
        for name in getattr(spec, key):
            if not NAME.match(name):
                raise ConfigError(f"{path}: {key}: name {name!r}: expected letters, digits, '_', '-', '.' "
                                  "(it names a folder)")
    for item in spec.set:
        if item.partition("=")[0].strip() == "learning.seed":
            raise ConfigError(f"{path}: set: {item!r}: learning.seed is set per cell by seeds:; remove it from set:")
    recordings: dict[str, Path] = {}
    sims: dict[str, SimSpec] = {}
    starts: dict[str, float] = {}
    heldouts: dict[str, Path] = {}
    for name, entry in spec.recordings.items():
        if isinstance(entry, dict) and list(entry) == ["sim"]:
            sims[name] = sim = _validated(SimSpec, entry["sim"] or {}, path, origins, ("recordings", name, "sim"))
            recordings[name] = folder = out / "recordings" / name
            saved = folder / "sim.json"
            if saved.is_file() and json.loads(saved.read_text()) != sim.model_dump():
                raise ConfigError(f"{path}: recordings.{name}.sim = {sim.model_dump()}: {folder} was simulated "
                                  f"with {saved.read_text().strip()}; remove it or choose another --out")
            if sim.heldout:
                heldouts[name] = folder / HELDOUT
            continue
        if not isinstance(entry, str):
            raise ConfigError(f"{path}: recordings.{name} = {entry!r}: expected a recording folder or "
                              "{sim: {seed: 0, duration: 60, ...}}")
        recordings[name] = _here(here, entry)
        try:
            starts[name] = Recording(recordings[name], lenient=True).time_span()[0]
        except RecordingError as exc:
            raise ConfigError(f"{path}: recordings.{name} = {entry!r}: {exc}") from None
    for name, folder_name in spec.heldout.items():
        if name not in spec.recordings:
            raise ConfigError(f"{path}: heldout.{name}: no recording named {name!r}; "
                              f"recordings: {', '.join(spec.recordings)}")
        heldouts[name] = root = _here(here, folder_name)
        images = sorted((root / "images").glob("*")) if (root / "images").is_dir() else []
        if not (any(p.suffix.lower() in (".png", ".jpg", ".jpeg") for p in images) and (root / "labels").is_dir()):
            raise ConfigError(f"{path}: heldout.{name} = {folder_name!r}: expected a folder holding images/ (PNG or "
                              f"JPEG) and labels/ (as `wvn sim` writes in RECORDING/heldout), but {root} does not")
    cells = []
    for name, entry in spec.configs.items():
        source = _source(here, entry, f"{path}: configs.{name}")
        for seed in spec.seeds:
            try:
                config = load_config(source, [*spec.set, f"learning.seed={seed}"])
            except ConfigError as exc:
                raise ConfigError(f"{path}: configs.{name}: {exc}") from None
            for rec, folder in recordings.items():
                identity = {"config": json.loads(json.dumps(config.model_dump())),
                            "recording": str(folder.resolve()), "seed": seed}
                heldout = str(heldouts[rec].resolve()) if rec in heldouts else None
                cells.append(Cell(name, rec, seed, identity, heldout))
    return Study(path, out, spec, cells, recordings, sims, starts)


def simulate_missing(study: Study, echo=print) -> None:
    """Write the {sim: ...} recordings not there yet (whole or not at all) and note where each starts."""
    from ...data.sim import parse_size, simulate

    for name, sim in study.sims.items():
        folder = study.recordings[name]
        if not (folder / "sim.json").is_file():
            echo(f"simulating recording {name} ({sim.duration:g} s, seed {sim.seed}) -> {folder}")
            tmp = folder.with_name(f".{name}.tmp")
            shutil.rmtree(tmp, ignore_errors=True)
            params = sim.model_dump()
            try:
                simulate(tmp, **{**params, "size": parse_size(params["size"])})
            except InputError as exc:
                raise ConfigError(f"{study.path}: recordings.{name}.sim: {exc}") from None
            (tmp / "sim.json").write_text(json.dumps(params))
            os.replace(tmp, folder)
        study.starts[name] = Recording(folder, lenient=True).time_span()[0]


def _here(base: Path, path: str) -> Path:
    p = Path(path).expanduser()
    return p if p.is_absolute() else base / p


def _is_path(text: str) -> bool:
    return text.endswith((".yaml", ".yml")) or "/" in text


def _source(here: Path, source, where: str):
    """A config entry as load_config takes it; paths (also in an inline `extends`) relative to the study."""
    if isinstance(source, str):
        return str(_here(here, source)) if _is_path(source) else source
    if isinstance(source, dict):
        base = source.get("extends")
        return {**source, "extends": str(_here(here, base))} if isinstance(base, str) and _is_path(base) else source
    raise ConfigError(f"{where} = {source!r} ({type(source).__name__}): expected a preset name, a YAML path "
                      "or an inline config mapping")


Model = TypeVar("Model", bound=BaseModel)


def _validated(model: type[Model], data, path: Path, origins: dict, prefix: tuple = ()) -> Model:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise problems_error(str(path), [describe(err, model, origins, prefix) for err in exc.errors()]) from None
