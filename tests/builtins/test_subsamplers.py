"""Subsamplers on real images: segment counts, id contracts, determinism under a seed."""


import cv2
import numpy as np
import pytest
import torch

from wvn_builtins.backbones.dino import DinoBackbone
from wvn_builtins.backbones.multiscale import MultiscaleBackbone
from wvn_builtins.subsamplers.random import RandomSubsampler
from wvn_builtins.subsamplers.slic import SlicSubsampler
from wvn_builtins.subsamplers.kmeans import fill_empty, kmeans_cosine
from wvn_builtins.subsamplers.stego_knn import StegoKnnSubsampler
from wvn_plugins.config import load_config
from wvn_plugins.core.errors import InputError
from wvn_plugins.core.images import centre_box, resize
from wvn_plugins.plugin.interfaces import Context
from wvn_plugins.core.types import Features

from tests.support.assets import ASSETS
NAMES = ["bahnhofstrasse_raw.png", "mountain_bike_trail_raw.png", "mpi_indoor_raw.png", "mpi_outdoor_raw.png",
         "forest_grass.png"]


def load_rgb(name, size=(224, 224)):
    image = cv2.cvtColor(cv2.imread(str(ASSETS / name)), cv2.COLOR_BGR2RGB)
    return cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def images():
    return [load_rgb(name) for name in NAMES]


@pytest.fixture(scope="module")
def dino_features(images):
    backbone = DinoBackbone(DinoBackbone.Params(model="vit_small_patch16_224.dino", weights="none"))
    return [backbone.extract(image) for image in images]


def assert_consecutive_ids(labels, shape):
    assert labels.dtype == torch.int64 and tuple(labels.shape) == shape
    ids = torch.unique(labels[labels >= 0])
    assert torch.equal(ids, torch.arange(len(ids)))
    return len(ids)


# --- slic -------------------------------------------------------------------------------


@pytest.mark.parametrize("params, asked", [(dict(), 100), (dict(n_segments=40, compactness=20.0), 40),
                                           (dict(downscale=1), 100)])
def test_slic_gives_about_the_asked_number_of_segments(images, params, asked):
    slic = SlicSubsampler(SlicSubsampler.Params(**params))
    for image in images:
        count = assert_consecutive_ids(slic.segment(image), (224, 224))
        assert 0.5 * asked <= count <= 1.5 * asked


def test_the_paper_slic_preset_gives_about_100_segments_on_the_real_images():
    """The paper's ~100 SLIC segments (Sec. 3.2.3): what the preset asks for, on the six shipped images as it sees them."""
    config = load_config("paper-slic")
    assert config.image_resize == "crop"
    slic = SlicSubsampler(SlicSubsampler.Params(**config.subsampler.params))
    counts = []
    for path in sorted(ASSETS.glob("*.png")):
        image = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        box = centre_box(image.shape[:2], (224, 224))
        counts.append(assert_consecutive_ids(slic.segment(resize(np.ascontiguousarray(box.of(image)), (224, 224))), (224, 224)))
    assert len(counts) == 6 and 90 <= np.mean(counts) <= 110 and min(counts) >= 75
    asked_100 = SlicSubsampler(SlicSubsampler.Params(n_segments=100)).segment(load_rgb(NAMES[0]))
    assert asked_100.max() + 1 < 90  # what 100 asked gives


def test_slic_covers_every_pixel_of_a_non_square_image():
    labels = SlicSubsampler().segment(load_rgb("mpi_outdoor_raw.png", size=(160, 240)))
    assert_consecutive_ids(labels, (160, 240))
    assert (labels >= 0).all()


@pytest.mark.parametrize("downscale", [1, 2])
def test_slic_segments_follow_the_image(downscale):
    """A two-colour image: no superpixel reaches more than downscale - 1 pixels across the edge."""
    image = np.zeros((224, 224, 3), np.uint8)
    image[:, :101] = (200, 40, 40)
    image[:, 101:] = (40, 160, 60)
    labels = SlicSubsampler(SlicSubsampler.Params(downscale=downscale)).segment(image).numpy()
    margin = downscale - 1
    assert not set(np.unique(labels[:, :101 - margin])) & set(np.unique(labels[:, 101 + margin:]))


# --- stego_knn --------------------------------------------------------------------------


@pytest.mark.parametrize("k", [20, 5])
def test_stego_knn_gives_exactly_k_segments(images, dino_features, k):
    knn = StegoKnnSubsampler(StegoKnnSubsampler.Params(k=k))
    for image, features in zip(images, dino_features):
        assert assert_consecutive_ids(knn.segment(image, features), (224, 224)) == k


def test_stego_knn_uses_stego_codes_when_the_backbone_has_them(images, dino_features):
    """Codes that split the image in two give two segments, whatever the dense features say."""
    features = dino_features[0]
    codes = torch.zeros(2, 14, 14)
    codes[0, :, :7], codes[1, :, 7:] = 1, 1
    with_codes = Features(dense=features.dense, stride=16, extras={"codes": codes})
    labels = StegoKnnSubsampler(StegoKnnSubsampler.Params(k=2)).segment(images[0], with_codes)
    assert (labels[:, :112] == labels[0, 0]).all() and (labels[:, 112:] == labels[0, -1]).all()
    dense_only = StegoKnnSubsampler(StegoKnnSubsampler.Params(k=2, input="dense")).segment(images[0], with_codes)
    assert not torch.equal(dense_only, labels)


def test_stego_knn_on_multiscale_features(images):
    features = MultiscaleBackbone().extract(images[1])
    assert assert_consecutive_ids(StegoKnnSubsampler().segment(images[1], features), (224, 224)) == 20


def test_stego_knn_is_deterministic_under_a_seed(images, dino_features):
    same = [StegoKnnSubsampler(context=Context(seed=3)).segment(images[2], dino_features[2]) for _ in range(2)]
    other = StegoKnnSubsampler(context=Context(seed=4)).segment(images[2], dino_features[2])
    assert torch.equal(same[0], same[1])
    assert not torch.equal(same[0], other)


def test_stego_knn_gives_k_segments_even_when_all_features_are_equal():
    image = np.zeros((64, 64, 3), np.uint8)
    features = Features(dense=torch.ones(8, 8, 8), stride=8)
    labels = StegoKnnSubsampler(StegoKnnSubsampler.Params(k=6)).segment(image, features)
    assert assert_consecutive_ids(labels, (64, 64)) == 6


def test_fill_empty_moves_worst_fitting_cells_from_clusters_that_can_spare_them():
    assign = torch.tensor([0, 0, 0, 1])  # clusters 2 and 3 are empty
    similarity = torch.tensor([[0.9, 0, 0, 0], [0.2, 0, 0, 0], [0.5, 0, 0, 0], [0, 1.0, 0, 0]])
    filled = fill_empty(assign, similarity, 4)
    assert filled.tolist() == [0, 2, 3, 1]  # cell 1 (worst fit) then cell 2; cluster 1's only cell stays


def test_stego_knn_rejects_more_segments_than_feature_cells(images, dino_features):
    with pytest.raises(InputError, match=r"k = 200 segments asked of a feature map of 14 x 14 = 196 cells"):
        StegoKnnSubsampler(StegoKnnSubsampler.Params(k=200)).segment(images[0], dino_features[0])



RELEASE_KMEANS = dict(init="first_image", centres="mean", tolerance=0.001, iterations=100)


def test_release_kmeans_starts_every_image_from_the_first_images_random_cells(images, dino_features):
    first = StegoKnnSubsampler(StegoKnnSubsampler.Params(**RELEASE_KMEANS))
    first.segment(images[0], dino_features[0])
    start = first.state_dict()["start"]
    cells = dino_features[0].dense.reshape(384, -1).T
    assert start.shape == (20, 384) and all((cells == row).all(1).any() for row in start)  # 20 cells of image 0
    after_first = first.segment(images[1], dino_features[1])
    assert torch.equal(first.state_dict()["start"], start)  # kept, not replaced by image 1's
    fresh = StegoKnnSubsampler(StegoKnnSubsampler.Params(**RELEASE_KMEANS))
    assert not torch.equal(fresh.segment(images[1], dino_features[1]), after_first)
    resumed = StegoKnnSubsampler(StegoKnnSubsampler.Params(**RELEASE_KMEANS))
    resumed.load_state_dict(first.state_dict())
    assert torch.equal(resumed.segment(images[1], dino_features[1]), after_first)
    for image, features in zip(images, dino_features):
        assert assert_consecutive_ids(first.segment(image, features), (224, 224)) == 20


def test_mean_centres_weigh_the_codes_by_their_length_spherical_ones_do_not():
    points = torch.randn(400, 6, generator=torch.Generator().manual_seed(0)) * torch.linspace(0.1, 5, 400)[:, None]
    unit = torch.nn.functional.normalize(points, dim=1)
    for centres, averaged in [("mean", points), ("spherical", unit)]:
        found, assign = kmeans_cosine(points, 4, 200, torch.Generator().manual_seed(1), centres=centres)
        for c in range(4):  # converged: each centre is its cluster's normalised average
            expected = torch.nn.functional.normalize(averaged[assign == c].mean(0), dim=0)
            torch.testing.assert_close(found[c], expected, atol=1e-5, rtol=0)


def test_the_tolerance_stops_k_means_once_the_centres_move_less():
    points = torch.randn(300, 5, generator=torch.Generator().manual_seed(2))
    one = kmeans_cosine(points, 5, 1, torch.Generator().manual_seed(0))
    stopped = kmeans_cosine(points, 5, 100, torch.Generator().manual_seed(0), tolerance=1e9)
    full = kmeans_cosine(points, 5, 100, torch.Generator().manual_seed(0))
    assert torch.equal(one[1], stopped[1]) and not torch.equal(one[1], full[1])

# --- random -----------------------------------------------------------------------------


def test_random_gives_exactly_n_single_pixels(images):
    labels = RandomSubsampler().segment(images[0])
    assert assert_consecutive_ids(labels, (224, 224)) == 100
    assert int((labels >= 0).sum()) == 100 and int((labels == -1).sum()) == 224 * 224 - 100


def test_random_is_deterministic_under_a_seed_and_new_per_frame(images):
    a, b = RandomSubsampler(context=Context(seed=1)), RandomSubsampler(context=Context(seed=1))
    first = [a.segment(images[0]) for _ in range(2)]
    assert all(torch.equal(x, b.segment(images[0])) for x in first)  # same seed: the same sequence
    assert not torch.equal(first[0], first[1])  # each frame draws new pixels
    assert not torch.equal(first[0], RandomSubsampler(context=Context(seed=2)).segment(images[0]))


def test_random_rejects_more_pixels_than_the_image_has():
    with pytest.raises(InputError, match=r"n = 100 pixels asked of an image of 8 x 8 = 64.*subsampler.params.n"):
        RandomSubsampler().segment(np.zeros((8, 8, 3), np.uint8))
