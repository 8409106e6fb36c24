"""`grid`: a subsampler that cuts the image into square cells of a regular grid."""

from pydantic import Field

from wvn_plugins import Params, Subsampler, hookimpl


class Grid(Subsampler):
    """Square cells of a regular grid: cells x cells segments per image."""

    name = "grid"  # what a config names: `subsampler: {name: grid}`
    needs_features = False  # segment() ignores the features: the runtime may run it beside the backbone

    class Params(Params):
        cells: int = Field(8, ge=1, le=64, description="cells per image side")

    def segment(self, image, features):
        # torch on first use, not at import: `wvn plugins` and `wvn config show` import this module and build nothing
        import torch

        h, w = image.shape[:2]
        n = self.params.cells
        rows, cols = torch.arange(h) * n // h, torch.arange(w) * n // w
        return rows[:, None] * n + cols[None, :]  # H x W int64, ids 0..n*n-1


@hookimpl
def register_subsamplers(register):
    register(Grid)
