"""The traversability network and its confidence (docs/learning.md).

One module holds everything inference needs, so a single ``state_dict`` carries it
between processes and into ``model.pt``: the MLP weights, the confidence statistics
(mu, sigma of the traversed segments' reconstruction losses) and the threshold.
"""

from __future__ import annotations

import torch
from torch import nn

CONFIDENCE_KINDS = ("gaussian", "linear")


class TraversabilityModel(nn.Module):
    """Shared trunk Linear(E, h0)-ReLU-...-Linear(h_{k-1}, h_k)-ReLU with two heads.

    The traversability head is Linear(h_k, 1) + sigmoid; the reconstruction head is
    Linear(h_k, E). The last trunk width is the auto-encoder's bottleneck.
    """

    conf_mu: torch.Tensor  # buffers, registered in __init__
    conf_sigma: torch.Tensor
    threshold: torch.Tensor

    def __init__(self, dim: int, hidden=(256, 32), confidence: str = "gaussian", k_sigma: float = 2.0):
        super().__init__()
        if confidence not in CONFIDENCE_KINDS:
            raise ValueError(f"confidence = {confidence!r}: expected one of {', '.join(CONFIDENCE_KINDS)}")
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

    @torch.no_grad()
    def fit_confidence(self, traversed_losses: torch.Tensor) -> None:
        """Fit N(mu, sigma) to the traversed segments' losses (paper: population sigma, 1/n)."""
        if traversed_losses.numel() == 0:
            return  # nothing to fit: keep the last statistics
        self.conf_mu.copy_(traversed_losses.mean())
        self.conf_sigma.copy_(traversed_losses.std(correction=0))

    def confidence(self, loss: torch.Tensor) -> torch.Tensor:
        """Map reconstruction losses to [0, 1] with the latest batch's mu and sigma.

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
        """x: (..., E) -> traversability and confidence, both (...)."""
        trav, reco = self(x)
        return trav, self.confidence(self.reconstruction_loss(x, reco))

    def describe(self) -> dict:
        """What is needed to rebuild this module before loading its state_dict."""
        return {"dim": self.dim, "hidden": self.hidden, "confidence": self.confidence_kind, "k_sigma": self.k_sigma}
