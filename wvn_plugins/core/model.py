"""The traversability network and its confidence (docs/learning.md).

One module holds everything inference needs, so a single ``state_dict`` carries it
between processes and into ``model.pt``: the MLP weights, the confidence statistics
(mu, sigma of the traversed segments' novelty), the threshold and, with `nearest`
novelty, the memory of walked segments.

Novelty is what makes a segment unfamiliar. `reconstruction` (paper): the auto-encoder's
reconstruction error, which falls where walked segments are many and stays high for a
terrain walked only briefly. `nearest`: the distance to the nearest remembered walked
segment, which is small for any terrain walked at all, however rarely (docs/learning.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

CONFIDENCE_KINDS = ("gaussian", "linear")
NOVELTY_KINDS = ("reconstruction", "nearest")
NEAREST_CHUNK = 4096  # query rows per distance matrix: bounds its memory at 4096 x memory_size floats


class TraversabilityModel(nn.Module):
    """Shared trunk Linear(E, h0)-ReLU-...-Linear(h_{k-1}, h_k)-ReLU with two heads.

    The traversability head is Linear(h_k, 1) + sigmoid; the reconstruction head is
    Linear(h_k, E). The last trunk width is the auto-encoder's bottleneck.
    """

    conf_mu: torch.Tensor  # buffers, registered in __init__
    conf_sigma: torch.Tensor
    threshold: torch.Tensor
    memory: torch.Tensor  # with `nearest` novelty only
    memory_count: torch.Tensor

    def __init__(self, dim: int, hidden=(256, 32), confidence: str = "gaussian", k_sigma: float = 2.0,
                 novelty: str = "reconstruction", memory_size: int = 0, centre: bool = False,
                 scale_by_confidence: bool = False):
        super().__init__()
        if confidence not in CONFIDENCE_KINDS:
            raise ValueError(f"confidence = {confidence!r}: expected one of {', '.join(CONFIDENCE_KINDS)}")
        if novelty not in NOVELTY_KINDS:
            raise ValueError(f"novelty = {novelty!r}: expected one of {', '.join(NOVELTY_KINDS)}")
        if novelty == "nearest" and memory_size < 1:
            raise ValueError(f"novelty 'nearest' needs memory_size >= 1, got {memory_size}")
        if centre and novelty != "nearest":
            raise ValueError(f"centre (novelty_centre 'image') needs novelty 'nearest', got {novelty!r}")
        widths = [dim, *hidden]
        layers: list[nn.Module] = []
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.trunk = nn.Sequential(*layers)
        self.trav_head = nn.Linear(widths[-1], 1)
        self.reco_head = nn.Linear(widths[-1], dim)
        self.dim = dim
        self.hidden = list(hidden)
        self.confidence_kind = confidence
        self.k_sigma = float(k_sigma)
        # Statistics of the latest training batch, and the self-chosen threshold.
        self.register_buffer("conf_mu", torch.tensor(0.0))
        self.register_buffer("conf_sigma", torch.tensor(1.0))
        self.register_buffer("threshold", torch.tensor(0.5))
        self.novelty_kind = novelty
        self.centre = centre  # `nearest` measured on embeddings less their image's mean (`as_compared`)
        self.scale_by_confidence = scale_by_confidence  # `score` publishes traversability x confidence
        if novelty == "nearest":  # walked segments' embeddings; the first memory_count rows are filled
            self.register_buffer("memory", torch.zeros(memory_size, dim))
            self.register_buffer("memory_count", torch.tensor(0))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (..., E) -> traversability (...) in [0, 1], reconstruction (..., E)."""
        z = self.trunk(x)
        return torch.sigmoid(self.trav_head(z)).squeeze(-1), self.reco_head(z)

    @staticmethod
    def reconstruction_loss(x: torch.Tensor, reconstruction: torch.Tensor) -> torch.Tensor:
        """Per-sample MSE over the E channels."""
        return ((reconstruction - x) ** 2).mean(dim=-1)

    @torch.no_grad()
    def nearest_distance(self, x: torch.Tensor, excluded: Sequence[tuple[torch.Tensor, torch.Tensor]] = ()) -> torch.Tensor:
        """Euclidean distance of each row of x (N x E) to its nearest remembered walked segment.

        `excluded`: blocks (rows, memories), index tensors, of pairs to leave out; a row with
        no memory left is at distance inf. Blocks, not an N x M mask: the left-out pairs are
        few, and a dense mask cost more than the distances. Rows go through in chunks, so the
        distance matrix stays bounded.
        """
        return self.nearest(x, excluded)[0]

    def nearest(self, x: torch.Tensor, excluded: Sequence[tuple[torch.Tensor, torch.Tensor]] = (),
                with_slot: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        """`nearest_distance`, and with `with_slot` the memory slot each distance is to (0 where it is inf)."""
        count = int(self.memory_count)
        slots = torch.zeros(x.shape[0], dtype=torch.int64, device=x.device) if with_slot else None
        if count == 0:
            return torch.full(x.shape[:1], float("inf"), device=x.device), slots
        memory = self.memory[:count]
        memory_norms = (memory * memory).sum(1)
        out = torch.empty(x.shape[0], device=x.device)
        for start in range(0, x.shape[0], NEAREST_CHUNK):
            rows = x[start:start + NEAREST_CHUNK]
            squared = torch.addmm(memory_norms[None, :], rows, memory.T, alpha=-2.0)  # |m|^2 - 2 x.m
            for block_rows, block_memories in excluded:
                inside = block_rows[(block_rows >= start) & (block_rows < start + len(rows))] - start
                squared[inside[:, None], block_memories[None, :]] = float("inf")
            if slots is None:  # inference: the distance alone
                nearest = squared.amin(dim=1)
            else:  # the slot, and the distance read at it; on a CPU numpy's argmin, ~10x torch's there
                slot = (torch.from_numpy(squared.numpy().argmin(axis=1)) if squared.device.type == "cpu"
                        else squared.argmin(dim=1))
                slots[start:start + NEAREST_CHUNK] = slot
                nearest = squared.gather(1, slot[:, None]).squeeze(1)
            out[start:start + NEAREST_CHUNK] = nearest + (rows * rows).sum(1)
        return out.clamp_min_(0).sqrt_(), slots

    def novelty(self, x: torch.Tensor, reconstruction: torch.Tensor) -> torch.Tensor:
        """Per-sample novelty of x (..., E), one image's rows: reconstruction MSE, or distance to the nearest
        walked segment (`as_compared`)."""
        if self.novelty_kind == "nearest":
            flat = x.reshape(-1, x.shape[-1]).detach()
            return self.nearest_distance(self.as_compared(flat)).reshape(x.shape[:-1])
        return self.reconstruction_loss(x, reconstruction)

    @torch.no_grad()
    def fit_confidence(self, traversed: torch.Tensor, quantile: float | None = None) -> None:
        """Fit the confidence to the traversed segments' novelty: c = 1 up to their mean (paper)
        or their `quantile`; sigma their population std (1/n), as the paper's equation."""
        if traversed.numel() == 0:
            return  # nothing to fit: keep the last statistics
        traversed = traversed.float()
        self.conf_mu.copy_(traversed.mean() if quantile is None else torch.quantile(traversed, quantile))
        self.conf_sigma.copy_(traversed.std(correction=0))

    def confidence(self, loss: torch.Tensor) -> torch.Tensor:
        """Map novelty (reconstruction losses or nearest distances) to [0, 1] with the fitted mu and sigma.

        gaussian (paper): 1 for L <= mu, else exp(-(L - mu)^2 / (2 (k sigma)^2)).
        linear (release): 1 up to lo = max(mu + (k - 1) sigma, 0), 0 from
        hi = mu + (k + 1) sigma, a straight line between.
        """
        mu, sigma, k = self.conf_mu, self.conf_sigma, self.k_sigma
        if self.confidence_kind == "gaussian":
            scale = torch.clamp(sigma * k, min=1e-12)  # sigma = 0: a step at mu
            c = torch.exp(-((loss - mu) ** 2) / (2 * scale**2))
            return torch.where(loss <= mu, torch.ones_like(c), c)
        lo = torch.clamp(mu + (k - 1) * sigma, min=0.0)
        hi = mu + (k + 1) * sigma
        c = torch.clamp((hi - loss) / torch.clamp(hi - lo, min=1e-12), 0.0, 1.0)
        return torch.where(loss <= lo, torch.ones_like(c), c)  # sigma = 0: lo = hi, 1 at mu

    @torch.no_grad()
    def score(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (..., E), one image's segments or pixels -> traversability and confidence, both (...)."""
        trav, reco = self(x)
        confidence = self.confidence(self.novelty(x, reco))
        return self.published(trav, confidence), confidence

    def as_compared(self, rows: torch.Tensor) -> torch.Tensor:
        """One image's rows (N x E) as `nearest` novelty compares them with the memory: as they are, or with
        `centre` less their mean, so that what a change of light common to the whole image moves alike is taken
        out (`novelty_centre: image`)."""
        return rows - rows.mean(dim=0, keepdim=True) if self.centre else rows

    def published(self, trav: torch.Tensor, confidence: torch.Tensor) -> torch.Tensor:
        """The traversability inference gives: the network's (paper), or with `scale_by_confidence` times the
        confidence, so unfamiliar ground is not given the score of the walked ground the network extrapolates."""
        return trav * confidence if self.scale_by_confidence else trav

    def describe(self) -> dict:
        """What is needed to rebuild this module before loading its state_dict."""
        spec = {"dim": self.dim, "hidden": self.hidden, "confidence": self.confidence_kind, "k_sigma": self.k_sigma}
        if self.novelty_kind == "nearest":  # models without a memory keep the description they always had
            spec.update(novelty="nearest", memory_size=int(self.memory.shape[0]))
        if self.centre:  # and models without these options too
            spec.update(centre=True)
        if self.scale_by_confidence:
            spec.update(scale_by_confidence=True)
        return spec
