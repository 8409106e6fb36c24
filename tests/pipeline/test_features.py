"""The per-frame feature extractor: image checks and conversions, plugin boundary checks, threading."""

import os
import threading

import cv2
import numpy as np
import pytest
import torch

from wvn_builtins.backbones.multiscale import MultiscaleBackbone
from wvn_builtins.subsamplers.slic import SlicSubsampler
from wvn_builtins.subsamplers.stego_knn import StegoKnnSubsampler
from wvn_plugins.config import load_config
from wvn_plugins.core.errors import ConfigError, InputError, PluginError
from wvn_plugins.core.images import centre_box, resize
from wvn_plugins.core.model import TraversabilityModel
from wvn_plugins.pipeline.build import build_pipeline
from wvn_plugins.pipeline.features import FeatureExtractor
from wvn_plugins.plugin.interfaces import Backbone, Subsampler
from wvn_plugins.core.pooling import segment_means
from wvn_plugins.core.types import Features

from tests.support.assets import ASSETS
SOURCE = str(ASSETS / "forest_clean.png")


@pytest.fixture(scope="module")
def photo():
    return cv2.cvtColor(cv2.imread(SOURCE), cv2.COLOR_BGR2RGB)  # 1440 x 1080


@pytest.fixture
def extractor():
    with FeatureExtractor(MultiscaleBackbone(), SlicSubsampler(), image_size=(224, 224)) as fx:
        yield fx


def test_a_real_frame_gives_resized_image_features_segments_and_timings(extractor, photo):
    resized, features, segments, timings, _ = extractor(photo, SOURCE)
    assert resized.shape == (224, 224, 3) and resized.dtype == np.uint8
    assert features.dense.shape == (14, 56, 56)
    assert segments.map.shape == (224, 224) and 50 <= segments.count <= 150
    torch.testing.assert_close(segments.embeddings, segment_means(features.dense, segments.map))
    assert set(timings) == {"resize", "backbone", "subsampler", "pooling", "total"}
    assert timings["total"] >= timings["backbone"] > 0


def test_a_non_square_image_size_is_height_by_width(photo):
    with FeatureExtractor(MultiscaleBackbone(), SlicSubsampler(), image_size=(160, 240)) as fx:
        resized, features, segments, _, _ = fx(photo)
    assert resized.shape == (160, 240, 3) and features.dense.shape == (14, 40, 60)
    assert segments.map.shape == (160, 240)


def test_grey_and_rgba_images_are_converted(extractor, photo):
    grey = cv2.cvtColor(photo, cv2.COLOR_RGB2GRAY)
    expected = extractor(np.repeat(grey[..., None], 3, axis=2)).features.dense
    for converted in (grey, grey[..., None]):
        assert torch.equal(extractor(converted).features.dense, expected)
    rgba = np.concatenate([photo, np.full(photo.shape[:2] + (1,), 77, np.uint8)], axis=2)
    assert torch.equal(extractor(rgba).features.dense, extractor(photo).features.dense)


@pytest.mark.parametrize("bad, seen", [
    (np.zeros((32, 32, 3), np.float32), "dtype float32"),
    (np.zeros((32, 32, 3), np.uint16), "dtype uint16"),
    (np.zeros((2, 32, 32, 3), np.uint8), "shape 2x32x32x3"),
    (np.zeros((32, 32, 2), np.uint8), "shape 32x32x2"),
    (np.zeros((0, 32, 3), np.uint8), "shape 0x32x3"),
    (np.zeros(5, np.uint8), "shape 5"),
    ([[1, 2], [3, 4]], "got a list"),
])
def test_bad_images_are_input_errors_naming_the_source_and_what_is_expected(extractor, bad, seen):
    with pytest.raises(InputError) as err:
        extractor(bad, SOURCE)
    message = str(err.value)
    assert f"image '{SOURCE}'" in message and seen in message
    assert "expected an RGB image as a uint8 array H x W x 3" in message



# --- image_resize: squash | crop ---------------------------------------------------------


@pytest.mark.parametrize("shape, size, box", [
    ((480, 640), (224, 224), (0, 80, 480, 480)),     # 4:3 landscape: the middle 480 columns
    ((224, 299), (224, 224), (0, 38, 224, 224)),     # the WVN images: 37.5 columns cut each side
    ((1080, 1440), (160, 240), (60, 0, 960, 1440)),  # a wider target than the image: rows cut
    ((640, 480), (224, 224), (80, 0, 480, 480)),     # portrait
    ((224, 224), (224, 224), (0, 0, 224, 224)),
])
def test_the_crop_is_the_largest_centred_box_of_the_target_aspect(shape, size, box):
    assert tuple(centre_box(shape, size)) == box


def test_crop_resizes_the_centre_box_and_says_which_part_of_the_image_it_saw(photo):
    with FeatureExtractor(MultiscaleBackbone(), SlicSubsampler(), (224, 224), image_resize="crop") as crop, \
            FeatureExtractor(MultiscaleBackbone(), SlicSubsampler(), (224, 224)) as squash:
        cropped, squashed = crop(photo), squash(photo)
    assert tuple(cropped.region) == (0, 180, 1080, 1080) and tuple(squashed.region) == (0, 0, 1080, 1440)
    np.testing.assert_array_equal(cropped.image, resize(np.ascontiguousarray(photo[:, 180:1260]), (224, 224)))
    assert not np.array_equal(cropped.image, squashed.image)


def test_crop_predicts_the_seen_region_and_leaves_the_border_unknown(photo):
    config = load_config("offline", ["image_resize=crop"])
    squash_pipeline = build_pipeline(load_config("offline"))
    pipeline = build_pipeline(config)
    model = TraversabilityModel(pipeline.backbone.dim)
    try:
        extraction = pipeline.extractor(photo)
        prediction = pipeline.predict(model, extraction, photo.shape[:2])
        seen = pipeline.inference.predict(model, extraction.features, extraction.segments, (1080, 1080))
        assert squash_pipeline.predict(model, squash_pipeline.extractor(photo), photo.shape[:2]).confidence.min() > 0
    finally:
        pipeline.close()
        squash_pipeline.close()
    for field in ("traversability", "confidence"):
        full = getattr(prediction, field)
        assert full.shape == photo.shape[:2] and full.dtype == np.float32
        np.testing.assert_array_equal(full[:, 180:1260], getattr(seen, field))
        assert not full[:, :180].any() and not full[:, 1260:].any()  # never seen: 0, and confidence 0
    assert prediction.confidence[:, 180:1260].min() > 0


def test_an_unknown_image_resize_is_a_config_error_naming_the_choices():
    with pytest.raises(ConfigError) as err:
        load_config("offline", ["image_resize=fit"])
    assert "image_resize" in str(err.value) and "'fit'" in str(err.value) and "'squash' or 'crop'" in str(err.value)

# --- plugin boundary checks -----------------------------------------------------------


class Broken(Backbone):
    """A backbone that returns what `make` gives."""

    name = "broken"
    dim = 4

    def __init__(self, make):
        super().__init__()
        self.make = make

    def extract(self, image):
        return self.make()


@pytest.mark.parametrize("make, complaint", [
    (lambda: Features(dense=torch.zeros(3, 7, 7), stride=32),
     r"dense features as a torch.float32 tensor of shape \[3, 7, 7\]"),
    (lambda: Features(dense=torch.zeros(4, 7, 7, dtype=torch.float64), stride=32), "torch.float64 tensor"),
    (lambda: Features(dense=torch.zeros(4, 49), stride=32), r"shape \[4, 49\]"),
    (lambda: Features(dense=torch.full((4, 7, 7), float("nan")), stride=32), "non-finite"),
    (lambda: Features(dense=torch.zeros(4, 7, 7), stride=0.0), "stride 0.0"),
    (lambda: Features(dense=torch.zeros(4, 7, 7), stride=32, extras={"codes": torch.zeros(2, 3, 3)}), "extras"),
    (lambda: torch.zeros(4, 7, 7), "returned a Tensor"),
])
def test_a_backbone_breaking_its_contract_is_named(make, complaint, photo):
    with FeatureExtractor(Broken(make), SlicSubsampler()) as fx, pytest.raises(PluginError) as err:
        fx(photo)
    assert "backbone 'broken'" in str(err.value)
    assert "expected" in str(err.value)
    assert err.match(complaint)


class Fixed(Subsampler):
    """A subsampler that returns a fixed map (or whatever `labels` is)."""

    name = "fixed"
    needs_features = False

    def __init__(self, labels):
        super().__init__()
        self.labels = labels

    def segment(self, image, features):
        return self.labels


@pytest.mark.parametrize("labels, complaint", [
    (torch.zeros(100, 100, dtype=torch.int64), r"shape \[100, 100\]"),
    (torch.zeros(224, 224, dtype=torch.int32), "torch.int32"),
    (np.zeros((224, 224), np.int64), "returned a ndarray"),
    (torch.full((224, 224), -2, dtype=torch.int64), "ids from -2"),
    (torch.full((224, 224), -1, dtype=torch.int64), "ids from -1 to -1"),
    (torch.arange(224 * 224).view(224, 224) % 3 * 2, r"no pixel has ids \[1, 3\]"),
    (torch.arange(224 * 224).view(224, 224) % 3 * 2 - 1, r"no pixel has ids \[0, 2\]"),  # some -1 too
    (torch.arange(224 * 224).view(224, 224) % 3 - (torch.arange(224 * 224).view(224, 224) == 5) * 4,
     "ids from -2 to 2"),  # one pixel of -2 among valid ids
])
def test_a_subsampler_breaking_its_contract_is_named_with_the_expected_shape(labels, complaint, photo):
    with FeatureExtractor(MultiscaleBackbone(), Fixed(labels)) as fx, pytest.raises(PluginError) as err:
        fx(photo)
    message = str(err.value)
    assert "subsampler 'fixed'" in message and "expected an int64 tensor of shape [224, 224]" in message
    assert err.match(complaint)


# --- threading ------------------------------------------------------------------------


class WhereItRuns(Subsampler):
    name = "where"

    def __init__(self, needs_features):
        super().__init__()
        self.needs_features = needs_features
        self.thread = None

    def segment(self, image, features):
        self.thread = threading.current_thread()
        assert (features is None) != self.needs_features
        return torch.zeros(image.shape[:2], dtype=torch.int64)


@pytest.mark.parametrize("needs_features, parallel, beside", [
    (False, True, True), (True, True, False), (False, False, False)])
def test_a_subsampler_without_features_runs_beside_the_backbone(needs_features, parallel, beside, photo):
    subsampler = WhereItRuns(needs_features)
    with FeatureExtractor(MultiscaleBackbone(), subsampler, parallel=parallel) as fx:
        fx(photo)
    assert (subsampler.thread is not threading.main_thread()) == beside


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs two cores")
@pytest.mark.parametrize("threads, beside", [(1, True), (os.cpu_count(), False)])
def test_by_default_it_runs_beside_only_when_torch_leaves_a_core_free(threads, beside, photo):
    default = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        subsampler = WhereItRuns(False)
        with FeatureExtractor(MultiscaleBackbone(), subsampler) as fx:
            fx(photo)
    finally:
        torch.set_num_threads(default)
    assert (subsampler.thread is not threading.main_thread()) == beside


def test_a_subsampler_needing_features_gets_them(photo):
    with FeatureExtractor(MultiscaleBackbone(), StegoKnnSubsampler(StegoKnnSubsampler.Params(k=7))) as fx:
        assert fx(photo).segments.count == 7
