"""Pixel-wise inference (paper Sec. 3.2.3): the network on every pixel's upsampled feature.

"Every pixel" is every pixel of the segment map (the image as the backbone saw it, e.g.
224 x 224); the two maps are then resized (bilinear) to the original image size.

The naive way upsamples the features (bilinear, align_corners=False) to E x H x W and
runs the network per pixel. The fast way (default) gives the same numbers without that
tensor, because bilinear upsampling is linear and every bilinear weight set sums to 1:

- layer 1 is linear: up(W1 F + b1) = W1 up(F) + b1, so it runs on the feature cells
  and only its (smaller) output is upsampled; the rest of the trunk runs per pixel;
- reconstruction error ||r - f||^2 = ||r||^2 - 2 r.f + ||f||^2 with r = Wr z + br:
  ||r||^2 is a quadratic form of the bottleneck z; r.f = z . up(Wr^T F) + up(br . F);
  and ||f||^2 of a bilinear mix of four cells needs only the dot products of each cell
  with its right, lower and diagonal neighbours, computed once on the cell grid.

With `nearest` novelty (a distance to remembered walked segments, which no linear trick
carries through the minimum) the fast way measures it per feature cell and interpolates
it bilinearly to the pixels; the naive way measures every pixel's upsampled feature.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from wvn_plugins import InferenceMode, Params, Prediction, hookimpl

from .segment import to_prediction

# torch is imported where it is used: `wvn plugins` and `wvn config` import this module and need none.


class PixelInference(InferenceMode):
    """The network on every pixel's bilinearly upsampled feature (exact, without upsampling E channels)."""

    name = "pixel"

    class Params(Params):
        method: Literal["fast", "naive"] = Field(
            "fast", description="'fast': same result without an E x H x W tensor; 'naive': upsample, then score"
        )

    def predict(self, model, features, segments, size) -> Prediction:
        import torch

        from .upsampled import score_fast, score_naive

        score = score_fast if self.params.method == "fast" else score_naive
        with torch.no_grad():
            f = features.dense.to(device=next(model.parameters()).device, dtype=torch.float32)
            trav, conf = score(model, f, tuple(segments.map.shape))
            return to_prediction(torch.stack([trav, conf], dim=-1).cpu().numpy(), size)


@hookimpl
def register_inference_modes(register):
    register(PixelInference)
