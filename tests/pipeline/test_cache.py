"""The feature cache (`wvn_plugins.pipeline.cache`): cached runs learn the same model bit for bit, damaged
entries are recomputed, several processes write one folder at once, the folder keeps to its limit, and a
folder that cannot be written leaves the run going."""

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.support import scenes
from wvn_plugins.config import load_config
from wvn_plugins.core.cache import FeatureCache, parse_size
from wvn_plugins.pipeline.cache import fingerprint, image_key
from wvn_plugins.runtime.replay import run_replay
from tests.support.cli import WVN
from tests.support.readonly import read_only

FAST = ["runtime.overlays=0", "runtime.checkpoint_period=1000"]


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(path, length=5.0)
    return path


@pytest.fixture(scope="module")
def uncached(walk, tmp_path_factory):
    out = tmp_path_factory.mktemp("uncached")
    return out, run_replay(load_config("offline", FAST), walk, out, progress=False)


def weights(out: Path) -> dict:
    return torch.load(out / "model.pt", weights_only=True)["model"]["state_dict"]


def same_model(a: Path, b: Path) -> bool:
    wa, wb = weights(a), weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def entries(folder: Path) -> list[Path]:
    return sorted(folder.glob("*/*.bin"))


def test_a_cached_run_learns_the_same_model_bit_for_bit(walk, uncached, tmp_path):
    cache = FeatureCache(tmp_path / "cache")
    first = run_replay(load_config("offline", FAST), walk, tmp_path / "a", progress=False, feature_cache=cache)
    frames = first["frames"]["processed"]
    # the backbone's features and SLIC's segments (it looks at the image alone) of every frame
    assert cache.counts == {"hits": 0, "stored": 2 * frames, "damaged": 0, "evicted": 0}
    assert len(entries(tmp_path / "cache")) == 2 * frames
    again = FeatureCache(tmp_path / "cache")
    second = run_replay(load_config("offline", FAST), walk, tmp_path / "b", progress=False, feature_cache=again)
    assert again.counts == {"hits": 2 * frames, "stored": 0, "damaged": 0, "evicted": 0}
    assert same_model(uncached[0], tmp_path / "a") and same_model(uncached[0], tmp_path / "b")
    assert second["training"]["loss_total"] == uncached[1]["training"]["loss_total"]
    # another seed trains another model from the same features: the key does not hold the seed
    seeded = FeatureCache(tmp_path / "cache")
    run_replay(load_config("offline", [*FAST, "learning.seed=3"]), walk, tmp_path / "c", progress=False,
               feature_cache=seeded)
    assert seeded.counts["hits"] == 2 * frames and not same_model(tmp_path / "a", tmp_path / "c")


def test_keys_change_with_every_input_they_depend_on(walk):
    from wvn_plugins.pipeline.build import build_pipeline

    def prefix(*overrides):
        pipeline = build_pipeline(load_config("offline", list(overrides)))
        pipeline.close()
        return fingerprint(pipeline.backbone)

    base = prefix()
    assert prefix() == base  # the same plugin, params and weights
    assert prefix("backbone.params.stride=8") != base
    assert prefix("learning.seed=4", "learning.lr=0.1") == base  # what the features do not depend on
    image = np.zeros((32, 32, 3), np.uint8)
    other = image.copy()
    other[5, 5, 1] = 1
    keys = {image_key(base, image), image_key(base, other), image_key(base, image[:16]), image_key(base + "x", image)}
    assert len(keys) == 4


def test_weights_are_part_of_the_key(tmp_path):
    from wvn_builtins.backbones.dino import DinoBackbone

    random = DinoBackbone(DinoBackbone.Params(model="vit_small_patch16_224.dino", weights="none"))
    assert fingerprint(random) == fingerprint(DinoBackbone(random.params))  # weights: none is one fixed draw
    state = {k: v.clone() for k, v in random.net.vit.state_dict().items()}
    state["blocks.0.mlp.fc1.bias"][0] += 1e-3
    torch.save(state, tmp_path / "w.pth")
    from_file = DinoBackbone(DinoBackbone.Params(model="vit_small_patch16_224.dino", weights=str(tmp_path / "w.pth")))
    assert fingerprint(from_file) != fingerprint(random)


def test_a_damaged_entry_is_recomputed_never_used(walk, uncached, tmp_path):
    folder = tmp_path / "cache"
    run_replay(load_config("offline", FAST), walk, tmp_path / "a", progress=False, feature_cache=FeatureCache(folder))
    damaged = entries(folder)[::7]
    for i, path in enumerate(damaged):
        data = bytearray(path.read_bytes())
        if i % 2:
            data[len(data) // 2] ^= 0x10  # one flipped bit in the arrays
        else:
            data = data[: len(data) // 3]  # cut short, as by a full disk
        path.write_bytes(bytes(data))
    cache = FeatureCache(folder)
    run_replay(load_config("offline", FAST), walk, tmp_path / "b", progress=False, feature_cache=cache)
    assert cache.counts["damaged"] == cache.counts["stored"] == len(damaged)
    assert same_model(uncached[0], tmp_path / "b")
    assert all(FeatureCache(folder).get(path.stem) is not None for path in damaged)  # whole again


def test_an_entry_gives_back_its_arrays_exactly_writable_and_a_short_one_none(tmp_path):
    cache = FeatureCache(tmp_path)
    arrays = {"dense": np.random.default_rng(0).standard_normal((384, 14, 14)).astype(np.float32),
              "labels": np.arange(224 * 224, dtype=np.int64).reshape(224, 224) % 115, "stride": np.array(16)}
    cache.put("ab" * 32, arrays)
    got = cache.get("ab" * 32)
    assert got is not None and got.keys() == arrays.keys()
    for name, array in arrays.items():
        assert got[name].dtype == array.dtype and got[name].shape == array.shape
        assert got[name].tobytes() == array.tobytes()
        assert got[name].flags.writeable  # torch.from_numpy takes it without a warning or a copy
    path = cache.path("ab" * 32)
    path.write_bytes(path.read_bytes()[:-1])  # one byte short
    assert cache.get("ab" * 32) is None and cache.counts["damaged"] == 1 and not path.exists()


WRITER = """
import sys
import numpy as np
from wvn_plugins.core.cache import FeatureCache
cache = FeatureCache(sys.argv[1])
for round in range(20):
    for k in range(12):  # the same keys as every other writer, with the same arrays, as two cells would
        cache.put(f"{k:064x}", {"dense": np.full((64, 28, 28), k, np.float32), "labels": np.arange(k + 1)})
        got = cache.get(f"{(k + 5) % 12:064x}")
        if got is not None and not (got["dense"] == (k + 5) % 12).all():
            sys.exit("read a wrong entry")
print(cache.counts["damaged"])
"""


def test_several_processes_write_one_folder_at_once(tmp_path):
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
             for _ in range(4)]
    outputs = [proc.communicate(timeout=120)[0] for proc in procs]
    assert [proc.returncode for proc in procs] == [0] * 4
    assert [int(out) for out in outputs] == [0] * 4  # no reader ever saw half an entry
    cache = FeatureCache(tmp_path)
    assert cache.info()["entries"] == 12 and not list(tmp_path.glob("*/*.tmp"))
    assert all((cache.get(f"{k:064x}")["dense"] == k).all() for k in range(12))


def test_the_folder_keeps_to_its_limit_least_recently_used_out(tmp_path):
    arrays = {"dense": np.zeros((256, 256), np.float32)}  # 256 KiB an entry
    cache = FeatureCache(tmp_path / "c", limit=parse_size("1.1M"))
    keys = [f"{k:064x}" for k in range(8)]
    for i, key in enumerate(keys):
        cache.put(key, arrays)
        os.utime(cache.path(key), (1000 + i, 1000 + i))  # a clock with distinct steps
        if i == 2:
            assert cache.get(keys[0]) is not None  # used again: now the most recent
            os.utime(cache.path(keys[0]), (1000 + i + 0.5, 1000 + i + 0.5))
    info = cache.info()
    assert info["bytes"] <= 1.1 * 2**20 and info["entries"] >= 3 and cache.counts["evicted"] == 8 - info["entries"]
    kept = {path.stem for path in entries(tmp_path / "c")}
    assert keys[-1] in kept and keys[1] not in kept  # the newest stays, the least recently used went first


def test_a_read_only_cache_is_read_and_the_run_goes_on_saying_so_once(walk, uncached, tmp_path):
    folder = tmp_path / "cache"
    half = FeatureCache(folder)
    run_replay(load_config("offline", FAST), walk, tmp_path / "half", progress=False, stop_at=2.0, feature_cache=half)
    lines: list[str] = []
    with read_only(folder):
        cache = FeatureCache(folder, warn=lines.append)
        run_replay(load_config("offline", FAST), walk, tmp_path / "b", progress=False, feature_cache=cache)
    assert cache.counts["hits"] == half.counts["stored"] > 0 and cache.counts["stored"] == 0
    assert len(lines) == 1 and str(folder) in lines[0] and "cannot write" in lines[0] and "goes on" in lines[0]
    assert same_model(uncached[0], tmp_path / "b")


def test_threads_failing_to_write_at_once_say_so_once(tmp_path):
    """The backbone's and the subsampler's threads store into one cache; both failing together is one line."""
    folder = tmp_path / "cache"
    folder.mkdir()
    for rounds in range(20):
        lines: list[str] = []
        cache = FeatureCache(folder, warn=lines.append)
        start = threading.Barrier(8)

        def store(i: int) -> None:
            start.wait()
            cache.put(f"{rounds:02x}{i:062x}", {"x": np.zeros(4, np.float32)})

        with read_only(folder):
            threads = [threading.Thread(target=store, args=(i,)) for i in range(8)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join()
        assert len(lines) == 1 and cache.unwritable and cache.counts["stored"] == 0, lines


def test_cli_run_and_cache_info_and_clear(walk, uncached, tmp_path):
    folder = tmp_path / "cache"
    run = [WVN, "run", "offline", "--recording", str(walk), "--quiet", "--feature-cache", str(folder),
           *[f"--set={item}" for item in FAST]]
    first = subprocess.run([*run, "--out", str(tmp_path / "a")], capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    frames = json.loads((tmp_path / "a" / "metrics.json").read_text())["frames"]["processed"]
    assert same_model(uncached[0], tmp_path / "a")
    info = subprocess.run([WVN, "cache", "info", str(folder)], capture_output=True, text=True)
    assert info.returncode == 0 and info.stdout.startswith(f"{folder}: {2 * frames} entries, ")
    cleared = subprocess.run([WVN, "cache", "clear", str(folder)], capture_output=True, text=True)
    assert cleared.returncode == 0 and f"removed {2 * frames} entries" in cleared.stdout
    assert entries(folder) == []
    bad = subprocess.run([*run, "--out", str(tmp_path / "b"), "--feature-cache-limit", "lots"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--feature-cache-limit" in bad.stderr and "'lots'" in bad.stderr


def test_dino_gives_a_batch_the_features_it_gives_each_image():
    from wvn_builtins.backbones.dino import DinoBackbone

    backbone = DinoBackbone(DinoBackbone.Params(model="vit_small_patch16_224.dino", weights="none"))
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (224, 224, 3), dtype=np.uint8) for _ in range(3)]
    for single, batched in zip((backbone.extract(image) for image in images), backbone.extract_batch(images)):
        assert batched.stride == single.stride == 16
        # exact on the development machine's CPU; other BLAS kernels may round a batch differently
        torch.testing.assert_close(batched.dense, single.dense, rtol=1e-5, atol=1e-5)


def test_a_batched_replay_extracts_each_frame_once_ahead_and_learns_the_same_model(walk, uncached, tmp_path,
                                                                                    monkeypatch):
    import threading

    from wvn_builtins.backbones.multiscale import MultiscaleBackbone
    from wvn_plugins.data.recording import Recording

    batches: list[tuple[int, str]] = []
    decoded: list[str] = []
    real, decode = MultiscaleBackbone.extract_batch, Recording._decode

    def counted(self, images):
        batches.append((len(images), threading.current_thread().name))
        return real(self, images)

    def counted_decode(self, ref, on_error):
        decoded.append(str(ref.file))
        return decode(self, ref, on_error)

    monkeypatch.setattr(MultiscaleBackbone, "extract_batch", counted)
    monkeypatch.setattr(Recording, "_decode", counted_decode)
    metrics = run_replay(load_config("offline", [*FAST, "runtime.backbone_batch=4"]), walk, tmp_path, progress=False)
    frames = metrics["frames"]["processed"]
    assert frames == uncached[1]["frames"]["processed"]
    sizes = [size for size, _ in batches]
    assert sum(sizes) == frames and set(sizes[:-1]) == {4}  # every frame once, four at a time
    # the first batch holds up its frame; each later one ran on the backbone lane, beside the frames before it
    assert batches[0][1] == "MainThread" and all(name.startswith("backbone") for _, name in batches[1:])
    assert len(decoded) == len(set(decoded)) == frames  # each image decoded once: the batch's copy is the frame's
    assert same_model(uncached[0], tmp_path)
    assert metrics["training"]["t"] == uncached[1]["training"]["t"]  # each frame still at its own time
