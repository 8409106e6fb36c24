"""Inference modes: the fast pixel path equals the naive one; segment painting; output contract."""


import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from wvn_builtins.backbones.dino import DinoBackbone
from wvn_builtins.backbones.multiscale import MultiscaleBackbone
from wvn_builtins.inference.pixel import PixelInference
from wvn_builtins.inference.upsampled import squared_norm_upsampled
from wvn_builtins.inference.segment import SegmentInference
from wvn_builtins.subsamplers.random import RandomSubsampler
from wvn_builtins.subsamplers.slic import SlicSubsampler
from wvn_plugins.core.model import TraversabilityModel
from wvn_plugins.core.pooling import segment_means
from wvn_plugins.core.types import Features, Segments

from tests.support.assets import ASSETS
ORIGINAL = (224, 299)  # the WVN camera images: 299 x 224


@pytest.fixture(scope="module")
def image():
    rgb = cv2.cvtColor(cv2.imread(str(ASSETS / "mountain_bike_trail_raw.png")), cv2.COLOR_BGR2RGB)
    assert rgb.shape[:2] == ORIGINAL
    return cv2.resize(rgb, (224, 224), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def dino_features(image):
    return DinoBackbone(DinoBackbone.Params(model="vit_small_patch16_224.dino", weights="none")).extract(image)


def model_for(features: Features, hidden=(256, 32)) -> TraversabilityModel:
    """A random model whose confidence is not saturated on these features."""
    torch.manual_seed(0)
    model = TraversabilityModel(features.dim, hidden=hidden).eval()
    pixels = F.interpolate(features.dense[None], scale_factor=4, mode="bilinear")[0].flatten(1).T
    with torch.no_grad():
        loss = model.reconstruction_loss(pixels, model(pixels)[1])
    model.conf_mu.fill_(float(loss.quantile(0.2)))
    model.conf_sigma.fill_(float(loss.std()) / 4)
    return model


def segments_of(labels: torch.Tensor, features: Features) -> Segments:
    return Segments(map=labels, embeddings=segment_means(features.dense, labels))


@pytest.mark.parametrize("hidden", [(256, 32), (64, 32, 16)])
def test_fast_pixel_inference_equals_the_naive_upsample_then_mlp(dino_features, image, hidden):
    model = model_for(dino_features, hidden)
    segments = segments_of(SlicSubsampler().segment(image), dino_features)
    fast = PixelInference().predict(model, dino_features, segments, (224, 224))
    naive = PixelInference(PixelInference.Params(method="naive")).predict(model, dino_features, segments, (224, 224))
    assert 0.05 < naive.confidence.mean() < 0.95  # not saturated, so the comparison means something
    np.testing.assert_allclose(fast.traversability, naive.traversability, atol=1e-5)
    np.testing.assert_allclose(fast.confidence, naive.confidence, atol=1e-4)


def test_fast_pixel_inference_equals_naive_on_multiscale_features_of_a_non_square_image():
    rgb = cv2.cvtColor(cv2.imread(str(ASSETS / "mpi_outdoor_raw.png")), cv2.COLOR_BGR2RGB)
    resized = cv2.resize(rgb, (240, 160), interpolation=cv2.INTER_AREA)
    features = MultiscaleBackbone(MultiscaleBackbone.Params(stride=6)).extract(resized)  # 27 x 40 cells
    model = model_for(features)
    segments = segments_of(SlicSubsampler().segment(resized), features)
    fast = PixelInference().predict(model, features, segments, ORIGINAL)
    naive = PixelInference(PixelInference.Params(method="naive")).predict(model, features, segments, ORIGINAL)
    np.testing.assert_allclose(fast.traversability, naive.traversability, atol=1e-5)
    np.testing.assert_allclose(fast.confidence, naive.confidence, atol=1e-4)


def test_squared_norm_of_upsampled_features_from_neighbour_dot_products():
    f = torch.randn(7, 5, 9)
    up = F.interpolate(f[None], size=(23, 31), mode="bilinear", align_corners=False)[0]
    torch.testing.assert_close(squared_norm_upsampled(f, (23, 31)), (up**2).sum(0), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("mode", [SegmentInference(), PixelInference()], ids=["segment", "pixel"])
def test_prediction_is_float32_in_unit_range_at_the_original_size(mode, dino_features, image):
    model = model_for(dino_features)
    segments = segments_of(SlicSubsampler().segment(image), dino_features)
    prediction = mode.predict(model, dino_features, segments, ORIGINAL)
    for values in (prediction.traversability, prediction.confidence):
        assert values.shape == ORIGINAL and values.dtype == np.float32
        assert values.min() >= 0 and values.max() <= 1


def test_segment_inference_paints_each_segment_with_its_score(dino_features, image):
    model = model_for(dino_features)
    labels = SlicSubsampler().segment(image)
    segments = segments_of(labels, dino_features)
    prediction = SegmentInference().predict(model, dino_features, segments, (224, 224))
    trav, conf = model.score(segments.embeddings)
    # exactly each segment's score (no resize at this size): what a cached and an uncached run compare
    np.testing.assert_array_equal(prediction.traversability, trav.numpy()[labels.numpy()])
    np.testing.assert_array_equal(prediction.confidence, conf.numpy()[labels.numpy()])


def test_pixels_in_no_segment_take_the_nearest_segments_score(dino_features, image):
    model = model_for(dino_features)
    labels = RandomSubsampler().segment(image)
    segments = segments_of(labels, dino_features)
    prediction = SegmentInference().predict(model, dino_features, segments, (224, 224))
    trav = model.score(segments.embeddings)[0].numpy()
    points = torch.nonzero(labels >= 0).float()
    for pixel in torch.tensor([[0, 0], [100, 37], [223, 223], [57, 190]]):
        distance = torch.cdist(pixel[None].float(), points)[0]
        nearest = points[distance == distance.min()].long()  # ties: any of the nearest will do
        candidates = trav[labels[nearest[:, 0], nearest[:, 1]].numpy()]
        assert np.abs(candidates - prediction.traversability[pixel[0], pixel[1]]).min() < 1e-6


def nearest_model_for(features: Features) -> TraversabilityModel:
    """A random model with `nearest` novelty that remembers a third of the feature cells."""
    torch.manual_seed(0)
    model = TraversabilityModel(features.dim, novelty="nearest", memory_size=300).eval()
    cells = features.dense.flatten(1).T
    remembered = cells[::3][:300]
    model.memory[: len(remembered)] = remembered
    model.memory_count.fill_(len(remembered))
    distance = model.nearest_distance(cells)
    model.conf_mu.fill_(float(distance.quantile(0.5)))
    model.conf_sigma.fill_(float(distance.std()) / 2)
    return model


def test_pixel_inference_with_nearest_novelty_interpolates_the_cells_distances(dino_features, image):
    model = nearest_model_for(dino_features)
    segments = segments_of(SlicSubsampler().segment(image), dino_features)
    h, w = dino_features.dense.shape[1:]
    # at the cell grid's own size the interpolation is the identity: fast and naive agree exactly
    grid = Segments(map=torch.zeros(h, w, dtype=torch.int64), embeddings=dino_features.dense.mean((1, 2))[None])
    fast = PixelInference().predict(model, dino_features, grid, (h, w))
    naive = PixelInference(PixelInference.Params(method="naive")).predict(model, dino_features, grid, (h, w))
    assert 0.05 < naive.confidence.mean() < 0.95
    np.testing.assert_allclose(fast.confidence, naive.confidence, atol=1e-4)
    np.testing.assert_allclose(fast.traversability, naive.traversability, atol=1e-5)
    # remembered cells are at distance 0: confidence 1 there
    remembered = torch.zeros(h * w, dtype=torch.bool)
    remembered[::3][:300] = True
    assert (fast.confidence.reshape(-1)[remembered.numpy()] == 1).all()
    # at the image size, the fast path's confidence is that of the bilinearly interpolated distance map
    fast = PixelInference().predict(model, dino_features, segments, (224, 224))
    per_cell = model.nearest_distance(dino_features.dense.flatten(1).T).view(1, 1, h, w)
    expected = model.confidence(F.interpolate(per_cell, size=(224, 224), mode="bilinear", align_corners=False)[0, 0])
    np.testing.assert_allclose(fast.confidence, expected.numpy(), atol=1e-6)


def test_centred_scaled_model_scores_pixels_and_segments_alike_and_ignores_light_common_to_the_image(
        dino_features, image):
    plain = nearest_model_for(dino_features)
    model = TraversabilityModel(dino_features.dim, novelty="nearest", memory_size=300, centre=True,
                                scale_by_confidence=True).eval()
    model.load_state_dict(plain.state_dict())
    cells = dino_features.dense.flatten(1).T
    remembered = (cells - cells.mean(0))[::3]  # as the trainer keeps them: centred
    model.memory[: len(remembered)] = remembered
    model.memory_count.fill_(len(remembered))
    h, w = dino_features.dense.shape[1:]
    grid = Segments(map=torch.zeros(h, w, dtype=torch.int64), embeddings=dino_features.dense.mean((1, 2))[None])
    fast = PixelInference().predict(model, dino_features, grid, (h, w))
    naive = PixelInference(PixelInference.Params(method="naive")).predict(model, dino_features, grid, (h, w))
    np.testing.assert_allclose(fast.confidence, naive.confidence, atol=1e-4)
    np.testing.assert_allclose(fast.traversability, naive.traversability, atol=1e-5)
    # published: the network's score times the confidence
    unscaled = PixelInference().predict(plain, dino_features, grid, (h, w)).traversability
    np.testing.assert_allclose(fast.traversability, unscaled * fast.confidence, atol=1e-6)
    assert (fast.confidence.reshape(-1)[::3] == 1).all() and fast.confidence.min() < 0.5
    # the same image in other light (every feature moved alike): the same confidence, pixel- and segment-wise
    lit = Features(dense=dino_features.dense + 0.5 * torch.randn(dino_features.dim, 1, 1, generator=torch.Generator().manual_seed(0)),
                   stride=dino_features.stride)
    np.testing.assert_allclose(PixelInference().predict(model, lit, grid, (h, w)).confidence, fast.confidence, atol=1e-4)
    segments = segments_of(SlicSubsampler().segment(image), dino_features)
    moved = Segments(map=segments.map, embeddings=segments.embeddings + lit.dense[:, 0, 0] - dino_features.dense[:, 0, 0])
    np.testing.assert_allclose(SegmentInference().predict(model, lit, moved, (224, 224)).confidence,
                               SegmentInference().predict(model, dino_features, segments, (224, 224)).confidence, atol=1e-4)
    assert not np.allclose(SegmentInference().predict(plain, lit, moved, (224, 224)).confidence,
                           SegmentInference().predict(plain, dino_features, segments, (224, 224)).confidence, atol=1e-2)


def test_segment_inference_with_nearest_novelty_scores_each_segments_distance(dino_features, image):
    model = nearest_model_for(dino_features)
    labels = SlicSubsampler().segment(image)
    segments = segments_of(labels, dino_features)
    prediction = SegmentInference().predict(model, dino_features, segments, (224, 224))
    distance = torch.cdist(segments.embeddings, model.memory[: int(model.memory_count)]).min(dim=1).values
    np.testing.assert_allclose(prediction.confidence, model.confidence(distance).numpy()[labels.numpy()], atol=1e-5)
