"""The traversability network and its confidence (SPEC section 4).

One module holds everything inference needs, so a single ``state_dict`` carries it
between processes and into ``model.pt``: the MLP weights, the confidence statistics
(mu, sigma of the traversed segments' reconstruction losses) and the threshold.
"""

from __future__ import annotations

import torch
from torch import nn


class TraversabilityModel(nn.Module):
    """Shared trunk Linear(E, h0)-ReLU-...-Linear(h_{k-1}, h_k)-ReLU with two heads.

    The traversability head is Linear(h_k, 1) + sigmoid; the reconstruction head is
    Linear(h_k, E). The last trunk width is the auto-encoder's bottleneck.
    """

    def __init__(self, dim: int, hidden=(256, 32), confidence: str = "gaussian", k_sigma: float = 2.0):
        super().__init__()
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

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (..., E) -> traversability (...) in [0, 1], reconstruction (..., E)."""
        z = self.trunk(x)
        return torch.sigmoid(self.trav_head(z)).squeeze(-1), self.reco_head(z)

    @staticmethod
    def reconstruction_loss(x: torch.Tensor, reconstruction: torch.Tensor) -> torch.Tensor:
        """Per-sample MSE over the E channels."""
        return ((reconstruction - x) ** 2).mean(dim=-1)

    def confidence(self, loss: torch.Tensor) -> torch.Tensor:
        """Map reconstruction losses to [0, 1] with the latest batch's mu and sigma."""
        mu, scale = self.conf_mu, self.conf_sigma * self.k_sigma
        scale = torch.clamp(scale, min=1e-12)
        if self.confidence_kind == "gaussian":
            c = torch.exp(-((loss - mu) ** 2) / (2 * scale**2))
            return torch.where(loss <= mu, torch.ones_like(c), c)
        # release: a linear ramp from 1 at mu to 0 at mu + k_sigma * sigma
        return torch.clamp(1 - (loss - mu) / scale, 0.0, 1.0)

    @torch.no_grad()
    def score(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (..., E) -> traversability and confidence, both (...)."""
        trav, reco = self(x)
        return trav, self.confidence(self.reconstruction_loss(x, reco))

    def describe(self) -> dict:
        """What is needed to rebuild this module before loading its state_dict."""
        return {"dim": self.dim, "hidden": self.hidden, "confidence": self.confidence_kind, "k_sigma": self.k_sigma}
