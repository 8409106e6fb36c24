"""Backbones: output contracts, weight files in the official layouts, safe loading, error messages."""

import os

import cv2
import numpy as np
import pytest
import timm
import torch
import torch.nn.functional as F
from safetensors.torch import save_file

from wvn_builtins.backbones.dino import DinoBackbone
from wvn_builtins.backbones.multiscale import MultiscaleBackbone
from wvn_builtins.backbones.stego import RELEASE_URL, StegoBackbone
from wvn_plugins.core.errors import CheckpointError, PluginError

from tests.support.assets import ASSETS
VIT16 = "vit_small_patch16_224.dino"
DINO16_URL = "https://dl.fbaipublicfiles.com/dino/dino_deitsmall16_pretrain/dino_deitsmall16_pretrain.pth"
IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


def official_dino_keys(depth=12):
    """Key names of the DINO repo's vision_transformer.py state dict (as in dino_deitsmall16_pretrain.pth)."""
    keys = ["cls_token", "pos_embed", "patch_embed.proj.weight", "patch_embed.proj.bias", "norm.weight", "norm.bias"]
    for i in range(depth):
        for part in ("norm1", "attn.qkv", "attn.proj", "norm2", "mlp.fc1", "mlp.fc2"):
            keys += [f"blocks.{i}.{part}.weight", f"blocks.{i}.{part}.bias"]
    return set(keys)


def load_rgb(name, size=(224, 224)):
    image = cv2.cvtColor(cv2.imread(str(ASSETS / name)), cv2.COLOR_BGR2RGB)
    return cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def image():
    return load_rgb("mountain_bike_trail_raw.png")


@pytest.fixture(scope="module")
def reference_vit():
    """A ViT-S/16 with weights no backbone has by default (seeded), and its own forward pass."""
    torch.manual_seed(7)
    return timm.create_model(VIT16, pretrained=False, num_classes=0).eval()


def reference_tokens(vit, image):
    """Patch tokens of the last block after the final norm, computed here from the timm model."""
    x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255
    x = (x - torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)) / torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    with torch.no_grad():
        tokens = vit.forward_features(x)[0, 1:]
    return tokens.T.reshape(384, 14, 14)


@pytest.fixture(scope="module")
def dino16():
    return DinoBackbone(DinoBackbone.Params(model=VIT16, weights="none"))


@pytest.fixture(scope="module")
def stego16():
    return StegoBackbone(StegoBackbone.Params(model=VIT16, weights="none"))


@pytest.fixture(scope="module")
def official_file(reference_vit, tmp_path_factory):
    path = tmp_path_factory.mktemp("dino") / "dino_deitsmall16_pretrain.pth"
    state = {k: v.clone() for k, v in reference_vit.state_dict().items()}
    assert set(state) == official_dino_keys()  # the layout of the official DINO files
    torch.save(state, path)
    return path


# --- output contracts ---------------------------------------------------------------


@pytest.mark.parametrize("make, dim, grid, stride", [
    (lambda request: request.getfixturevalue("dino16"), 384, (14, 14), 16.0),
    (lambda request: request.getfixturevalue("stego16"), 90, (14, 14), 16.0),
    (lambda request: MultiscaleBackbone(), 14, (56, 56), 4.0),
    (lambda request: MultiscaleBackbone(MultiscaleBackbone.Params(stride=8, scales=[1, 3], energy_scales=[1, 3])),
     14, (28, 28), 8.0),
], ids=["dino", "stego", "multiscale", "multiscale-stride8"])
def test_features_have_the_declared_shape_dtype_and_stride(make, dim, grid, stride, image, request):
    backbone = make(request)
    features = backbone.extract(image)
    assert backbone.dim == dim == features.dim
    assert features.dense.shape == (dim, *grid) and features.dense.dtype == torch.float32
    assert features.stride == stride
    assert torch.isfinite(features.dense).all()


def test_a_non_square_image_gives_a_non_square_grid(dino16):
    image = load_rgb("mpi_outdoor_raw.png", size=(160, 240))
    assert dino16.extract(image).dense.shape == (384, 10, 15)
    assert MultiscaleBackbone().extract(image).dense.shape == (14, 40, 60)


def test_stego_exposes_its_codes_for_stego_knn(stego16, image):
    features = stego16.extract(image)
    assert torch.equal(features.extras["codes"], features.dense)


# --- DINO weight files --------------------------------------------------------------


def test_official_dino_file_loads_and_reproduces_the_model(official_file, reference_vit, image):
    backbone = DinoBackbone(DinoBackbone.Params(model=VIT16, weights=str(official_file)))
    torch.testing.assert_close(backbone.extract(image).dense, reference_tokens(reference_vit, image))


def test_dino_full_training_checkpoint_loads_its_teacher(reference_vit, tmp_path, image):
    """DINO's *_full_checkpoint.pth: teacher weights under module.backbone., plus the projection head."""
    teacher = {f"module.backbone.{k}": v for k, v in reference_vit.state_dict().items()}
    teacher["module.head.last_layer.weight_g"] = torch.ones(65536, 1)
    path = tmp_path / "checkpoint.pth"
    torch.save({"teacher": teacher, "student": {}, "epoch": 100}, path)
    backbone = DinoBackbone(DinoBackbone.Params(model=VIT16, weights=str(path)))
    torch.testing.assert_close(backbone.extract(image).dense, reference_tokens(reference_vit, image))


def test_timm_safetensors_file_loads_and_reproduces_the_model(reference_vit, tmp_path, image):
    path = tmp_path / "model.safetensors"  # the file timm keeps on the Hugging Face hub
    save_file({k: v.contiguous() for k, v in reference_vit.state_dict().items()}, str(path))
    backbone = DinoBackbone(DinoBackbone.Params(model=VIT16, weights=str(path)))
    torch.testing.assert_close(backbone.extract(image).dense, reference_tokens(reference_vit, image))


def test_missing_file_says_what_to_download_from_where_and_which_key_to_set(tmp_path):
    with pytest.raises(PluginError) as err:
        DinoBackbone(DinoBackbone.Params(model=VIT16, weights=str(tmp_path / "nope.pth")))
    message = str(err.value)
    assert "nope.pth' does not exist" in message
    assert DINO16_URL in message
    assert "backbone.params.weights: /path/to/dino_deitsmall16_pretrain.pth" in message


def test_hub_unreachable_says_what_to_download(monkeypatch, tmp_path):
    import huggingface_hub.constants as hub

    monkeypatch.setattr(hub, "HF_HUB_OFFLINE", True)  # as without network: no download, no retries
    monkeypatch.setattr(hub, "HF_HUB_CACHE", str(tmp_path))
    with pytest.raises(PluginError) as err:
        DinoBackbone(DinoBackbone.Params(model=VIT16, weights="hub"))
    assert "Hugging Face hub (timm/vit_small_patch16_224.dino)" in str(err.value)
    assert DINO16_URL in str(err.value) and "backbone.params.weights" in str(err.value)


def test_a_file_for_another_vit_names_the_model_it_fits(official_file):
    with pytest.raises(PluginError, match="It holds a vit_small_patch16_224.dino ViT: set backbone.params.model"):
        DinoBackbone(DinoBackbone.Params(model="vit_small_patch8_224.dino", weights=str(official_file)))


def test_a_corrupt_file_is_a_checkpoint_error_naming_it(tmp_path):
    path = tmp_path / "broken.pth"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="broken.pth' is corrupt"):
        DinoBackbone(DinoBackbone.Params(model=VIT16, weights=str(path)))


# --- STEGO checkpoints ----------------------------------------------------------------


class TrainingConfig:
    """Stands for the OmegaConf DictConfig a Lightning checkpoint pickles as its hyper-parameters."""

    def __init__(self):
        self.content = {"dim": 90, "model_type": "vit_small", "dino_patch_size": 16}

    def __getstate__(self):
        return {"_content": self.content}


class RunsCode:
    """A pickle that, unpickled the usual way, writes a marker file: it must never run."""

    def __init__(self, marker, via_exec):
        self.marker, self.via_exec = str(marker), via_exec

    def __reduce__(self):
        if self.via_exec:
            return (exec, (f"open({self.marker!r}, 'w').write('ran')",))
        return (os.system, (f"touch {self.marker}",))


def stego_checkpoint(path, vit, head, layout, payload=None):
    """A PyTorch Lightning .ckpt in the layout of the STEGO release or of the WVN authors' package."""
    vit_prefix, linear, nonlinear = {
        "stego": ("net.model.", "net.cluster1.", "net.cluster2."),
        "wvn": ("backbone.model.", "segmentation_head.linear.", "segmentation_head.nonlinear."),
    }[layout]
    state = {vit_prefix + k: v for k, v in vit.state_dict().items()}
    state.update({linear + "0." + p: head[f"linear.{p}"] for p in ("weight", "bias")})
    state.update({nonlinear + f"{i}.{p}": head[f"nonlinear.{i}.{p}"] for i in (0, 2) for p in ("weight", "bias")})
    state.update({"cluster_probe.clusters": torch.randn(27, 90), "linear_probe.weight": torch.randn(27, 90, 1, 1)})
    torch.save({
        "epoch": 3, "global_step": 7000, "pytorch-lightning_version": "1.4.9", "state_dict": state,
        "optimizer_states": [{"state": {}, "param_groups": [{"lr": 5e-4}]}],
        "hyper_parameters": {"n_classes": 27, "cfg": TrainingConfig(), **(payload or {})},
    }, path)


@pytest.fixture(scope="module")
def head():
    g = torch.Generator().manual_seed(3)
    return {"linear.weight": torch.randn(90, 384, 1, 1, generator=g) * 0.05,
            "linear.bias": torch.randn(90, generator=g),
            "nonlinear.0.weight": torch.randn(384, 384, 1, 1, generator=g) * 0.05,
            "nonlinear.0.bias": torch.randn(384, generator=g),
            "nonlinear.2.weight": torch.randn(90, 384, 1, 1, generator=g) * 0.05,
            "nonlinear.2.bias": torch.randn(90, generator=g)}


def reference_codes(tokens, head):
    x = tokens[None]
    linear = F.conv2d(x, head["linear.weight"], head["linear.bias"])
    hidden = F.relu(F.conv2d(x, head["nonlinear.0.weight"], head["nonlinear.0.bias"]))
    return (linear + F.conv2d(hidden, head["nonlinear.2.weight"], head["nonlinear.2.bias"]))[0]


@pytest.mark.parametrize("layout", ["stego", "wvn"])
def test_stego_checkpoint_loads_safely_and_reproduces_the_codes(layout, reference_vit, head, image, tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "stego.ckpt"
    stego_checkpoint(path, reference_vit, head, layout, {"callback": RunsCode(marker, via_exec=True)})
    backbone = StegoBackbone(StegoBackbone.Params(model=VIT16, weights=str(path)))
    assert not marker.exists(), "loading the checkpoint ran code from it"
    features = backbone.extract(image)
    codes = reference_codes(reference_tokens(reference_vit, image), head)
    assert backbone.dim == 90
    torch.testing.assert_close(features.dense, codes, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(features.extras["codes"], codes, atol=1e-4, rtol=1e-4)


def test_stego_can_output_the_dino_features_under_its_codes(reference_vit, head, image, tmp_path):
    path = tmp_path / "stego.ckpt"
    stego_checkpoint(path, reference_vit, head, "stego")
    backbone = StegoBackbone(StegoBackbone.Params(model=VIT16, weights=str(path), output="dino"))
    features = backbone.extract(image)
    assert backbone.dim == 384
    torch.testing.assert_close(features.dense, reference_tokens(reference_vit, image))
    assert features.extras["codes"].shape == (90, 14, 14)


def test_a_checkpoint_calling_os_system_is_refused_and_nothing_runs(reference_vit, head, tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "evil.ckpt"
    stego_checkpoint(path, reference_vit, head, "stego", {"x": RunsCode(marker, via_exec=False)})
    with pytest.raises(CheckpointError, match="names posix.system, which could run code"):
        StegoBackbone(StegoBackbone.Params(model=VIT16, weights=str(path)))
    assert not marker.exists()
    torch.load(path, weights_only=False)  # the unsafe way: the payload is real and runs
    assert marker.exists()


def test_a_file_that_is_not_a_stego_checkpoint_says_which_keys_it_expected(official_file):
    with pytest.raises(PluginError, match=r"not a STEGO checkpoint.*net\.model\.\*.*backbone\.model\.\*"):
        StegoBackbone(StegoBackbone.Params(model=VIT16, weights=str(official_file)))


def test_stego_hub_without_a_published_checkpoint_says_what_to_download():
    with pytest.raises(PluginError) as err:
        StegoBackbone(StegoBackbone.Params(model="vit_small_patch8_224.dino", weights="hub"))
    message = str(err.value)
    assert "no published STEGO checkpoint is known for model 'vit_small_patch8_224.dino'" in message
    assert RELEASE_URL in message and "backbone.params.weights: /path/to/cocostuff27_vit_base_5.ckpt" in message


# --- multiscale: telling terrain apart ------------------------------------------------

# Terrain as the project's simulator paints it: scikit-image's photos, tinted. Mud has the
# path's gravel and colour, only smoother and a little darker; lighting varies per image.
TERRAIN = {  # texture, zoom, blur, RGB tint, contrast, brightness
    "path": ("gravel", 1.0, 0.0, (0.62, 0.55, 0.45), 1.0, 0.0),
    "mud": ("gravel", 1.0, 1.5, (0.62, 0.55, 0.45), 0.7, -0.05),
    "grass": ("grass", 1.0, 0.0, (0.35, 0.60, 0.25), 1.0, 0.0),
    "tall grass": ("grass", 2.0, 0.0, (0.45, 0.55, 0.20), 1.2, -0.05),
    "bush": ("grass", 0.5, 0.0, (0.20, 0.40, 0.15), 1.3, -0.15),
    "wall": ("brick", 1.0, 0.0, (0.60, 0.40, 0.35), 1.0, 0.0),
    "trunk": ("brick", 0.5, 1.0, (0.40, 0.30, 0.20), 0.8, -0.15),
}


def terrain_image(kind, half, rng):
    """A 224 x 224 image of one terrain, cut from the left (half=0) or right half of its photo."""
    from skimage import data

    texture, zoom, blur, tint, contrast, brightness = TERRAIN[kind]
    grey = getattr(data, texture)().astype(np.float32) / 255
    grey = cv2.resize(grey, None, fx=zoom, fy=zoom) if zoom != 1 else grey
    grey = np.tile(grey, (2, 2)) if zoom < 1 else grey  # keep two halves of at least 224 pixels
    grey = cv2.GaussianBlur(grey, (0, 0), blur) if blur else grey
    H, W = grey.shape
    x0 = int(rng.integers(0, W // 2 - 224)) + half * (W // 2)
    y0 = int(rng.integers(0, H - 224))
    grey = grey[y0:y0 + 224, x0:x0 + 224]
    grey = (grey - grey.mean()) * contrast + 0.5 + brightness
    rgb = grey[..., None] * np.float32(tint) * 2 * rng.uniform(0.85, 1.15)
    return (np.clip(rgb, 0, 1) * 255).astype(np.uint8)


def test_multiscale_tells_terrain_apart_and_texture_separates_mud_from_path():
    """On 16 x 16-pixel patches (4 x 4 cells, half a SLIC segment of 224 x 224 / 100): the segments average cells."""
    from sklearn.linear_model import LogisticRegression

    rng = np.random.default_rng(0)
    backbone = MultiscaleBackbone()
    cells = {half: ([], []) for half in (0, 1)}  # train on the left halves of the photos, test on the right
    for label, kind in enumerate(TERRAIN):
        for half in (0, 1):
            for _ in range(2):
                f = backbone.extract(terrain_image(kind, half, rng)).dense.numpy()  # E x 56 x 56
                f = f.reshape(f.shape[0], 14, 4, 14, 4).mean(axis=(2, 4))
                x = f.reshape(f.shape[0], -1).T
                cells[half][0].append(x)
                cells[half][1].append(np.full(len(x), label))
    (x_train, y_train), (x_test, y_test) = [(np.concatenate(a), np.concatenate(b)) for a, b in cells.values()]

    def accuracy(columns):
        clf = LogisticRegression(max_iter=1000).fit(x_train[:, columns], y_train)
        predicted = clf.predict(x_test[:, columns])
        path_or_mud = y_test <= 1
        return (predicted == y_test).mean(), (predicted[path_or_mud] == y_test[path_or_mud]).mean()

    overall, path_mud = accuracy(slice(None))
    assert overall > 0.97 and path_mud > 0.95, (overall, path_mud)
    _, path_mud_by_colour = accuracy(slice(0, 6))  # the six Lab channels alone
    assert path_mud_by_colour < 0.85, path_mud_by_colour


def test_multiscale_texture_beside_an_obstacle_stays_that_of_the_ground():
    """Texture is pooled over the cell, so a trunk's edges do not spill onto the grass beside it.

    The grass cells next to the trunk (0-8 pixels from it) against the same grass without the
    trunk, in within-grass standard deviations: with the earlier 1.5-2-cell texture windows the
    orientation and energies there moved by up to 4.7 (mean 1.7); each shifted grass cell
    looks unfamiliar to the auto-encoder and was scored down, a ring around every obstacle.
    """
    rng = np.random.default_rng(0)
    backbone = MultiscaleBackbone()
    shifts = []
    for _ in range(4):
        grass, trunk = terrain_image("grass", 0, rng), terrain_image("trunk", 0, rng)
        beside = grass.copy()
        beside[:, 112:] = trunk[:, 112:]  # the trunk begins at cell column 28 of 56
        f, g = (backbone.extract(x).dense.numpy()[6:] for x in (beside, grass))  # texture channels
        shifts.append(np.abs(f[:, :, 26:28] - g[:, :, 26:28]).mean(axis=(1, 2)) / g[:, :, 4:16].std(axis=(1, 2)))
    shift = np.mean(shifts, axis=0)
    assert shift.max() < 2 and shift.mean() < 1, shift


def test_multiscale_contrast_textures_stay_put_when_the_light_dims():
    """`texture: contrast`: the energies of log(L* + 16), which a dimmer light (the linear RGB halved, as
    under a cloud or in shade) leaves alone; those of L* fall with it, in within-terrain standard deviations."""
    def linear(s):  # the sRGB transfer function and its inverse, as OpenCV's Lab conversion reads them
        return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)

    def srgb(v):
        return np.where(v <= 0.0031308, v * 12.92, 1.055 * v ** (1 / 2.4) - 0.055)

    light = linear(terrain_image("grass", 0, np.random.default_rng(0)).astype(np.float32) / 255)
    lit, dim = ((srgb(light * k) * 255).round().astype(np.uint8) for k in (1.0, 0.5))
    moved = {}
    for texture in ("lightness", "contrast"):
        backbone = MultiscaleBackbone(MultiscaleBackbone.Params(texture=texture))
        f, g = (backbone.extract(x).dense.numpy()[-2:] for x in (lit, dim))  # the energies, last
        moved[texture] = (np.abs((f - g).mean(axis=(1, 2))) / f.std(axis=(1, 2))).max()
    assert moved["contrast"] < 0.05 and moved["lightness"] > 0.3, moved


def test_multiscale_features_are_normalised_on_real_images():
    backbone = MultiscaleBackbone()
    for name in ("bahnhofstrasse_raw.png", "mountain_bike_trail_raw.png", "mpi_indoor_raw.png", "forest_grass.png"):
        dense = backbone.extract(load_rgb(name)).dense
        assert dense.abs().max() < 3, name  # fixed constants map every channel to about [-1, 1]
        assert (dense.std(dim=(1, 2)) > 0.01).all(), name  # and no channel is constant


def test_dino_features_are_deterministic(dino16, image):
    assert torch.equal(dino16.extract(image).dense, dino16.extract(image).dense)


def test_multiscale_default_energies_barely_move_with_viewing_distance():
    """Why `energy_scales` defaults to the finest scale: coarse energies of one terrain change with its distance."""
    import dataclasses
    import math

    from wvn_plugins.data import sim

    world = sim.make_world(1, 30.0)
    world = dataclasses.replace(world, obstacles=())
    camera = sim.front_camera(320, 240)
    image, _, classes = sim.render(world, camera, sim.base_pose(*sim._at(world.route, 4.0, 6.0)) @ camera.T_base_camera)
    grass = cv2.resize(classes.astype(np.uint8), (56, 56), interpolation=cv2.INTER_NEAREST) == sim.GRASS
    rows = (np.arange(56) + 0.5) * 240 / 56 - 0.5  # flat ground: distance from the ray's depression
    depression = math.radians(20) - np.arctan((camera.K[1, 2] - rows) / camera.K[1, 1])
    distance = np.where(depression > 0, 0.6 / np.tan(np.maximum(depression, 1e-3)), np.inf)[:, None]
    near, far = grass & (distance < 2.5), grass & (distance > 5) & (distance < 10)
    assert near.sum() > 1000 and far.sum() > 100
    small = cv2.resize(image, (224, 224), interpolation=cv2.INTER_AREA)
    shift = {}  # of the gradient and blob energies, far from near, in within-class standard deviations
    for scale in (1.0, 4.0):
        f = MultiscaleBackbone(MultiscaleBackbone.Params(energy_scales=[scale])).extract(small).dense.numpy()[-2:]
        shift[scale] = np.abs(f[:, far].mean(1) - f[:, near].mean(1)) / f[:, near].std(1)
    assert (shift[1.0] < 2).all() and (shift[4.0] > 3).all(), shift


def test_multiscale_ratio_chroma_keeps_a_terrains_colour_when_the_light_dims():
    """'ratio' a*, b* stay put on a darker copy of a view; 'lab' a*, b* and L* (both) move with the light."""
    image = load_rgb("forest_grass.png")
    dark = (image.astype(np.float32) * 0.8 + 0.5).astype(np.uint8)  # the light at 80 %: intensities scale

    def shift(chroma):  # per channel, mean |change| in within-image standard deviations
        backbone = MultiscaleBackbone(MultiscaleBackbone.Params(chroma=chroma))
        f, g = backbone.extract(image).dense, backbone.extract(dark).dense
        return ((f - g).abs().mean(dim=(1, 2)) / f.std(dim=(1, 2))).numpy()

    ratio, lab = shift("ratio"), shift("lab")
    chroma, lightness = [1, 2, 4, 5], [0, 3]  # (L*, a*, b*) of the cell, then of its context
    assert (ratio[chroma] < 0.1).all(), ratio
    assert (lab[chroma] > 2 * ratio[chroma]).all(), (lab, ratio)
    assert (ratio[lightness] > 0.3).all() and np.allclose(ratio[lightness], lab[lightness])  # brightness still counts
