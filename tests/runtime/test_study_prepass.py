"""The study's feature pre-pass (`wvn_plugins.runtime.study.prepass`): real worker processes fill the study's
cache with a share of the frames each before the cells, every cell then reads all its features from it, and
the models are bit for bit those of the study without a cache; a damaged or read-only cache is handled as a
cell handles it (recomputed; the study goes on without it)."""

import json
import re
import shutil
from pathlib import Path

import pytest
import torch
import yaml

from tests.support import scenes
from tests.support.readonly import read_only
from wvn_plugins.data.recording import Recording
from wvn_plugins.runtime.study import run_study

CELLS = ["slic/walk/seed0", "lr/walk/seed0"]  # two configs that learn differently from the same features


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("prepass")
    scenes.write_walk(root / "walk", length=4.0)
    study = {"configs": {"slic": "offline", "lr": {"extends": "offline", "learning": {"lr": 0.003}}},
             "seeds": [0], "recordings": {"walk": "walk"},
             "set": ["runtime.overlays=0", "runtime.checkpoint_period=1000"]}
    (root / "study.yaml").write_text(yaml.safe_dump(study, sort_keys=False))
    return root


def study(root: Path, out: str, **kwargs) -> tuple[dict, list[str]]:
    lines: list[str] = []
    result = run_study(root / "study.yaml", out=root / out, workers=2, echo=lines.append, **kwargs)
    assert not result["failed"], "\n".join(lines)
    return result, lines


@pytest.fixture(scope="module")
def uncached(root):
    return study(root, "none", feature_cache=False)


@pytest.fixture(scope="module")
def prepassed(root, uncached):
    return study(root, "cached", status_period=0.2)


def same_models(a: Path, b: Path) -> bool:
    for cell in CELLS:
        wa, wb = (torch.load(out / "cells" / cell / "model.pt", weights_only=True)["model"]["state_dict"]
                  for out in (a, b))
        if wa.keys() != wb.keys() or not all(torch.equal(wa[k], wb[k]) for k in wa):
            return False
    return True


def job_lines(lines: list[str]) -> list[str]:
    return [line for line in lines if line.startswith("[pre-pass ")]


def test_no_prepass_without_a_cache(uncached):
    assert not [line for line in uncached[1] if "pre-pass" in line]


def test_the_prepass_fills_the_cache_and_every_cell_reads_all_from_it(root, uncached, prepassed):
    _, lines = prepassed
    assert "feature pre-pass: 1 group of cells with the same features, 2 jobs, each a share of the frames" in lines
    done = job_lines(lines)
    assert len(done) == 2, lines
    frames = [int(re.search(r": (\d+) frames of ", line).group(1)) for line in done]  # type: ignore[union-attr]
    stored = [int(re.search(r"(\d+) entries stored, 0 already there", line).group(1)) for line in done]  # type: ignore[union-attr]
    assert sum(frames) == Recording(root / "walk").frame_count("front") and min(frames) > 0
    assert stored == [2 * n for n in frames]  # features and SLIC segments of each frame
    # its progress: the status lines name the running jobs and their bars (in their logs, with the totals)
    assert any(" pre-pass jobs ended; running: pre-pass slic/walk part " in line for line in lines), lines
    logs = [(root / "cached" / "prepass" / "slic" / "walk" / f"part{k}" / "log.txt").read_text() for k in (0, 1)]
    assert all(f"{n}/{n} [" in log for n, log in zip(frames, logs)), logs
    for cell in CELLS:  # no cell computed a feature: all there before it started
        folder = root / "cached" / "cells" / cell
        processed = json.loads((folder / "metrics.json").read_text())["frames"]["processed"]
        assert f"{2 * processed} entries used, 0 stored" in (folder / "log.txt").read_text()
    assert same_models(root / "none", root / "cached")


def test_damaged_entries_are_recomputed_by_the_prepass(root, uncached, prepassed):
    cache = root / "damaged-cache"
    shutil.copytree(root / "cached" / "feature-cache", cache)
    for entry in sorted(cache.glob("*/*.bin"))[:3]:
        data = bytearray(entry.read_bytes())
        data[len(data) // 2] ^= 0xFF
        entry.write_bytes(data)
    _, lines = study(root, "damaged", feature_cache=cache)
    damaged = [int(m.group(1)) for line in job_lines(lines) if (m := re.search(r"(\d+) damaged ones", line))]
    assert sum(damaged) == 3, lines
    for cell in CELLS:
        log = (root / "damaged" / "cells" / cell / "log.txt").read_text()
        assert ", 0 stored" in log and "damaged ones" not in log, log
    assert same_models(root / "none", root / "damaged")


def test_a_read_only_cache_stops_the_prepass_and_the_cells_go_on(root, uncached):
    cache = root / "read-only-cache"
    cache.mkdir()
    with read_only(cache):
        _, lines = study(root, "read-only", feature_cache=cache)
    done = job_lines(lines)
    assert len(done) == 2 and all("the feature cache cannot be written" in line and "stopped after 1 of" in line
                                  for line in done), lines
    for cell in CELLS:  # each cell says so once, in its log, and learns what it learns without a cache
        log = (root / "read-only" / "cells" / cell / "log.txt").read_text()
        assert log.count("cannot write") == 1, log
    assert not list(cache.iterdir())
    assert same_models(root / "none", root / "read-only")


def test_a_backbone_the_cache_may_not_keep_gets_no_prepass(root, tmp_path, monkeypatch, capsys):
    from wvn_builtins.backbones.multiscale import MultiscaleBackbone
    from wvn_plugins.config import load_config
    from wvn_plugins.core.cache import FeatureCache
    from wvn_plugins.runtime.study.prepass import run_prepass

    monkeypatch.setattr(MultiscaleBackbone, "cacheable", False)
    job = {"config": load_config("offline").model_dump(), "recording": str(root / "walk"), "part": 0, "parts": 2}
    cache = FeatureCache(tmp_path / "cache")
    assert run_prepass(tmp_path, job, cache) == 0
    assert "nothing to do, backbone 'multiscale' is not cached" in capsys.readouterr().out
    assert cache.counts["stored"] == 0 and not (tmp_path / "cache").exists()


def test_a_cache_smaller_than_the_features_evicts_and_the_cells_recompute_what_it_lost(root, uncached, prepassed):
    full = sum(entry.stat().st_size for entry in (root / "cached" / "feature-cache").glob("*/*.bin"))
    limit = full // 4  # room for a quarter of the study's features
    _, lines = study(root, "small", feature_cache_limit=limit)
    assert sum(int(m.group(1)) for line in job_lines(lines) if (m := re.search(r"(\d+) entries stored", line)))
    for cell in CELLS:  # each cell found some of its frames evicted, computed them again and stored them
        log = (root / "small" / "cells" / cell / "log.txt").read_text()
        used, stored = map(int, re.search(r"(\d+) entries used, (\d+) stored", log).groups())  # type: ignore[union-attr]
        processed = json.loads((root / "small" / "cells" / cell / "metrics.json").read_text())["frames"]["processed"]
        assert stored > 0 and used + stored == 2 * processed and "evicted" in log, log
    kept = sum(entry.stat().st_size for entry in (root / "small" / "feature-cache").glob("*/*.bin"))
    assert kept <= limit
    assert same_models(root / "none", root / "small")
