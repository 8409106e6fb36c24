"""Per-segment means without upsampled features equal the SPEC's upsample-then-average."""


import cv2
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from wvn_builtins.subsamplers.slic import SlicSubsampler
from wvn_plugins.core.errors import InputError
from wvn_plugins.core.pooling import segment_means, upsample

from tests.support.assets import ASSETS


def naive_means(features: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """SPEC section 1 literally: bilinear upsampling to the map's size, then a mean per segment."""
    up = F.interpolate(features[None], size=tuple(labels.shape), mode="bilinear", align_corners=False)[0]
    n = int(labels.max()) + 1
    return torch.stack([up[:, labels == i].mean(dim=1) for i in range(n)])


def test_equals_naive_mean_on_slic_segments_of_a_real_image():
    image = cv2.cvtColor(cv2.imread(str(ASSETS / "mountain_bike_trail_raw.png")), cv2.COLOR_BGR2RGB)
    image = cv2.resize(image, (224, 224), interpolation=cv2.INTER_AREA)
    labels = SlicSubsampler().segment(image)
    features = torch.randn(384, 28, 28, generator=torch.Generator().manual_seed(0))
    means = segment_means(features, labels)
    assert means.shape == (int(labels.max()) + 1, 384)
    torch.testing.assert_close(means, naive_means(features, labels), atol=1e-5, rtol=1e-5)


@settings(max_examples=40, deadline=None)
@given(E=st.integers(1, 6), h=st.integers(1, 9), w=st.integers(1, 9), H=st.integers(1, 40), W=st.integers(1, 40),
       n=st.integers(1, 12), seed=st.integers(0, 2**16))
def test_equals_naive_mean_for_any_sizes_with_unsegmented_pixels(E, h, w, H, W, n, seed):
    generator = torch.Generator().manual_seed(seed)
    n = min(n, H * W)
    labels = torch.full((H * W,), -1, dtype=torch.int64)
    chosen = torch.randperm(H * W, generator=generator)[: max(n, (H * W) // 2)]
    labels[chosen] = torch.arange(len(chosen)) % n  # every id present, about half the pixels in none
    labels = labels.view(H, W)
    features = torch.randn(E, h, w, generator=generator)
    torch.testing.assert_close(segment_means(features, labels), naive_means(features, labels), atol=1e-5, rtol=1e-5)


def test_a_one_pixel_segment_gets_the_bilinear_feature_at_that_pixel():
    features = torch.arange(2 * 3 * 4, dtype=torch.float32).view(2, 3, 4)
    labels = torch.full((12, 16), -1, dtype=torch.int64)
    labels[5, 7] = 0
    expected = F.interpolate(features[None], size=(12, 16), mode="bilinear", align_corners=False)[0, :, 5, 7]
    torch.testing.assert_close(segment_means(features, labels)[0], expected)


def test_upsample_equals_torch_bilinear():
    x = torch.randn(5, 7, 11)
    torch.testing.assert_close(upsample(x, (30, 17)),
                               F.interpolate(x[None], size=(30, 17), mode="bilinear", align_corners=False)[0],
                               atol=1e-5, rtol=1e-5)


def test_ids_with_a_gap_are_rejected_with_the_missing_ids():
    labels = torch.zeros(8, 8, dtype=torch.int64)
    labels[:, 4:] = 2  # id 1 has no pixel
    with pytest.raises(InputError, match=r"ids \[1\] have no pixel"):
        segment_means(torch.randn(3, 2, 2), labels)


def test_a_map_without_segments_is_rejected():
    with pytest.raises(InputError, match="no segment"):
        segment_means(torch.randn(3, 2, 2), torch.full((8, 8), -1, dtype=torch.int64))


def test_float64_features_pool_to_float32_means():
    features = torch.randn(4, 3, 3, dtype=torch.float64)
    labels = torch.arange(36).view(6, 6) // 12  # three horizontal bands
    means = segment_means(features, labels)
    assert means.dtype == torch.float32
    torch.testing.assert_close(means, naive_means(features.float(), labels))
