"""Online learning: losses, confidence, threshold and the training step (SPEC section 4).

The trainer knows nothing of the mission graph: it takes any objects with
``.embeddings`` (N_i x E float32) and ``.labels`` (N_i, tau_n in [0, 1], 0 = untraversed),
and, for `nearest` novelty, their ``.id`` and time ``.t``; it samples ``batch_nodes`` of
them per step, and leaves in the model's buffers (confidence mu/sigma, threshold, the
memory of walked segments) everything inference needs.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np
import torch

from ..config import LearningConfig
from ..core.model import TraversabilityModel
from .model_file import build_model

# Negatives of the ROC: untraversed segments the model is unsure about (paper Sec. 3.5).
NEGATIVE_CONFIDENCE = 0.5


class NodeLike(Protocol):
    @property
    def embeddings(self) -> torch.Tensor: ...  # N x E float32

    @property
    def labels(self) -> torch.Tensor: ...  # N float32, tau_n in [0, 1], 0 = untraversed

    @property
    def id(self) -> int: ...  # unique and stable across checkpoints (`nearest` novelty reads it)

    @property
    def t(self) -> float: ...  # seconds: the time of the node's frame (`nearest` novelty reads it)


def traversability_loss(
    pred: torch.Tensor, tau: torch.Tensor, confidence: torch.Tensor, reduction: str = "sum",
    untraversed: str = "weighted", look_weight: torch.Tensor | None = None,
    neighbour_tau: torch.Tensor | None = None,
) -> torch.Tensor:
    """Traversed: (f - tau)^2; untraversed: (1 - c) f^2 with c detached ('weighted', the paper's),
    times `look_weight` where given (`look_weights`, `untraversed: coverage`).

    `untraversed: 'propagate'` reads c as the chance that an untraversed segment is ground of
    the kind its nearest walked memory is: c (f - tau_nn)^2 + (1 - c) f^2, with `neighbour_tau`
    that memory's tau. Familiar unwalked ground is then pulled towards what walking its look
    taught (walkable, or mud's low tau) instead of left to the walked segments alone; with
    c = 0 it is the paper's push. The minimum is at f = c tau_nn.

    `untraversed: 'nonnegative'` treats the untraversed segments as unlabelled rather than
    negative (a non-negative PU risk, Kiryo et al. 2017): their term is N_U x max(0, mean_U f^2
    - pi mean_P f^2), pi = mean_U c the share of them that looks walked: what is subtracted is
    the push that walkable ground among them would get, and it stops once they are, on
    average, that far below the walked ones, instead of driving all of them to 0.
    reduction 'sum' (paper), 'mean' over all segments (release) or 'none' (per segment,
    'weighted' only).
    """
    traversed = tau > 0
    if untraversed in ("weighted", "coverage", "propagate"):
        c = confidence.detach()
        push = 1 - c
        if look_weight is not None:
            push = push * look_weight
        unwalked = push * pred**2
        if untraversed == "propagate":  # and the pull towards the nearest walked memory's tau
            if neighbour_tau is None:
                raise ValueError("untraversed 'propagate' needs neighbour_tau: the tau of each segment's nearest "
                                 "walked memory")
            unwalked = unwalked + c * (pred - neighbour_tau) ** 2
        return _reduce(torch.where(traversed, (pred - tau) ** 2, unwalked), reduction)
    if untraversed != "nonnegative":
        raise ValueError(f"untraversed = {untraversed!r}: expected 'weighted', 'coverage', 'propagate' or 'nonnegative'")
    if reduction not in ("sum", "mean"):
        raise ValueError(f"reduction = {reduction!r} with untraversed 'nonnegative': expected 'sum' or 'mean' "
                         "(the risk is of the batch, not per segment)")
    walked, unlabelled = pred[traversed], pred[~traversed]
    risk = ((walked - tau[traversed]) ** 2).sum()
    if len(unlabelled):
        prior = confidence.detach()[~traversed].mean()
        walked_push = (walked**2).mean() if len(walked) else pred.new_zeros(())
        risk = risk + len(unlabelled) * torch.clamp((unlabelled**2).mean() - prior * walked_push, min=0)
    return risk / len(pred) if reduction == "mean" else risk


def look_weights(x: torch.Tensor, untraversed: torch.Tensor, radius: float) -> torch.Tensor:
    """A weight per row of x: for untraversed rows 1 / (the batch's untraversed rows within `radius`
    of it, itself included), scaled to a mean of 1 over them; 1 for the others.

    What the loss pushes down is then each look among the untraversed segments about
    equally, not each segment, as the memory's coverage keeps walked terrains by their look:
    meant so that a walkable terrain seen beside the path in every frame (park's grass)
    does not outweigh its few walked segments by its count. Measured on the dev worlds and
    not adopted (docs/learning.md, "Each look counted once").
    """
    weight = torch.ones(len(x), device=x.device)
    rows = x[untraversed].detach()
    if len(rows):
        distances = torch.cdist(rows, rows).fill_diagonal_(0)  # the matrix-product form leaves ~1e-4 there
        alike = (distances <= radius).sum(dim=1).float()  # >= 1: each row is alike to itself
        rarity = 1 / alike
        weight[untraversed] = rarity / rarity.mean()
    return weight


def reconstruction_loss(per_segment: torch.Tensor, traversed: torch.Tensor, reduction: str = "sum") -> torch.Tensor:
    """Per-segment reconstruction losses counted for traversed segments only."""
    return _reduce(per_segment[traversed], reduction)


def _reduce(values: torch.Tensor, reduction: str) -> torch.Tensor:
    if reduction == "sum":
        return values.sum()
    if reduction == "mean":
        return values.mean()
    if reduction == "none":
        return values
    raise ValueError(f"reduction = {reduction!r}: expected 'sum', 'mean' or 'none'")


def roc_segments(
    scores: torch.Tensor, traversed: torch.Tensor, confidence: torch.Tensor,
    tau: torch.Tensor | None = None, min_tau: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The segments of a batch that enter the ROC: (scores, is_positive), both 1-D numpy.

    Positives are traversed segments, negatives untraversed ones with confidence < 0.5;
    the rest are left out. With `min_tau`, a traversed segment whose tau is below it (ground
    walked with poor tracking: mud) is a negative instead: the threshold then separates
    good ground from bad, not walked from unwalked.
    """
    negative = ~traversed & (confidence < NEGATIVE_CONFIDENCE)
    positive = traversed
    if min_tau is not None and tau is not None:
        positive = traversed & (tau >= min_tau)
        negative = negative | (traversed & (tau < min_tau))
    keep = (positive | negative).cpu().numpy()
    return scores.detach().cpu().numpy()[keep], positive.cpu().numpy()[keep]


def roc_threshold(scores: np.ndarray, positive: np.ndarray, target_fpr: float) -> tuple[float | None, str | None]:
    """The threshold where the FPR of these ROC segments reaches the target: (threshold, None) or (None, reason).

    A segment counts as traversable when its score >= threshold (scikit-learn's
    convention); the threshold is the largest one whose FPR >= target_fpr, the same as
    the first point of scikit-learn's `roc_curve(drop_intermediate=False)` there. Only
    negatives move the FPR, so that is the k-th highest negative score, k the fewest
    negatives with k / n >= target_fpr: one partial sort (0.01 ms) instead of the whole
    ROC curve (2.3 ms for the 20 pooled batches of a step). Without both classes there
    is no ROC and the caller keeps its last threshold.
    """
    if not positive.any():
        return None, "no traversed segment in the batch"
    if positive.all():
        return None, f"no untraversed segment with confidence < {NEGATIVE_CONFIDENCE} in the batch"
    if not np.isfinite(scores).all():
        return None, "non-finite traversability scores"
    negatives = scores[~positive]
    n = len(negatives)
    # k / n in floating point, as the FPR is computed: rounds like a literal target k/n
    k = int(np.argmax(np.arange(1, n + 1) / n >= target_fpr)) + 1
    return float(np.partition(negatives, n - k)[n - k]), None


def otsu_threshold(scores: np.ndarray) -> tuple[float | None, str | None]:
    """The cut that best splits these scores in two (Otsu's: the largest between-class variance
    over a 256-bin histogram): (threshold, None) or (None, reason).

    It reads no label: where the loss lets familiar unwalked ground score as its walked
    neighbour does (`untraversed: propagate`), the ROC's negatives hold much of it and the
    ROC's cut climbs into it; the scores themselves still fall in two groups.
    """
    if not len(scores):
        return None, "no segment in the batch"
    if not np.isfinite(scores).all():
        return None, "non-finite traversability scores"
    if scores.min() == scores.max():
        return None, f"every score is {scores.min():.3g}: nothing to split"
    from skimage.filters import threshold_otsu  # scikit-image, which SLIC already needs

    return float(threshold_otsu(scores)), None


def select_threshold(
    scores: torch.Tensor, traversed: torch.Tensor, confidence: torch.Tensor, target_fpr: float
) -> tuple[float | None, str | None]:
    """Self-supervised threshold from the ROC of one batch (SPEC section 4): (threshold, None) or (None, reason)."""
    return roc_threshold(*roc_segments(scores, traversed, confidence), target_fpr)


@dataclass(frozen=True)
class StepResult:
    """What one training step did, as plain numbers for metrics and observers."""

    step: int  # steps done, this one included
    t: float  # recording (or wall) time of the step
    loss_total: float
    loss_trav: float
    loss_reco: float
    threshold: float  # the model's threshold after this step
    threshold_kept: bool  # True: no ROC this step, the last threshold stays
    threshold_reason: str | None  # why it was kept
    n_nodes: int
    n_segments: int
    n_traversed: int
    n_negatives: int  # ROC negatives: untraversed with confidence < 0.5
    conf_mu: float
    conf_sigma: float


class Trainer:
    """Seeded online trainer: Adam on the confidence-weighted losses, one batch per step."""

    def __init__(self, dim: int, config: LearningConfig | None = None, device=torch.device("cpu")):
        self.config = config = config if config is not None else LearningConfig()
        self.device = torch.device(device)
        # Seed the initialisation without touching the caller's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            model = build_model(dim, config)
        self.model = model.to(self.device)
        # One fused kernel for all parameters: ~0.6 ms of a ~6 ms CPU step saved.
        fused = self.device.type in ("cpu", "cuda")
        optimizer = torch.optim.AdamW if config.weight_decay else torch.optim.Adam  # Adam: the paper's, bit for bit
        self.optimizer = optimizer(self.model.parameters(), lr=config.lr, weight_decay=config.weight_decay,
                                   fused=fused or None)
        self.generator = torch.Generator().manual_seed(config.seed)  # node sampling, CPU on any device
        self.steps = 0
        self.non_finite_steps = 0  # updates skipped for a loss that was not finite (the learner counts them)
        # the threshold's segments (scores, is_positive) of the latest threshold_window batches: the ROC's,
        # or with `threshold_rule: otsu` all of them
        self.roc_window: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=config.threshold_window)
        # novelty of the traversed segments of the latest confidence_window batches
        self.novelty_window: deque[torch.Tensor] = deque(maxlen=config.confidence_window)
        self.memory = (WalkedMemory(self.model, self.generator, config.memory_keep)
                       if config.novelty == "nearest" else None)

    def step(self, valid_nodes: Sequence[NodeLike], t: float = 0.0) -> StepResult | None:
        """One update on a random batch of valid nodes; None until more than min_valid_nodes exist, and
        None, with no update, when the batch's loss is not finite (counted in `non_finite_steps`)."""
        cfg, model = self.config, self.model
        if len(valid_nodes) <= cfg.min_valid_nodes:  # min_valid_nodes >= 0: never an empty batch
            return None
        picked = torch.randperm(len(valid_nodes), generator=self.generator)[: cfg.batch_nodes].tolist()
        nodes = [valid_nodes[i] for i in picked]
        x = torch.cat([n.embeddings for n in nodes]).to(self.device, torch.float32)
        tau = torch.cat([n.labels for n in nodes]).to(self.device, torch.float32)
        if x.ndim != 2 or x.shape[1] != model.dim or tau.shape != x.shape[:1]:
            raise ValueError(
                f"nodes give embeddings {tuple(x.shape)} and labels {tuple(tau.shape)}; "
                f"expected N x {model.dim} and N"
            )
        traversed = tau > 0
        replayed = self.memory.sample(cfg.memory_replay) if self.memory is not None and cfg.memory_replay else None

        pred, reco = model(x)
        per_segment = model.reconstruction_loss(x, reco)
        neighbour_tau = None  # `untraversed: propagate`: the tau of each segment's nearest walked memory
        if self.memory is None:
            novelty = per_segment.detach()
        else:  # compared with walked segments of other times, then the new ones remembered
            seen = x  # what novelty compares: the rows, or with `centre` each node's less its image's mean
            if model.centre:
                seen = torch.cat([model.as_compared(rows) for rows in x.split([len(n.labels) for n in nodes])])
            novelty, slots = self.memory.distance(seen, nodes, cfg.memory_gap, with_slot=cfg.untraversed == "propagate")
            neighbour_tau = None if slots is None else self.memory.taus.to(self.device)[slots]
            self.memory.offer(nodes, seen, tau, means=x - seen if model.centre else None)
        walked = novelty[traversed]
        self.novelty_window.append(walked[torch.isfinite(walked)])
        model.fit_confidence(torch.cat(tuple(self.novelty_window)), cfg.confidence_quantile)
        confidence = model.confidence(novelty)
        look_weight = (look_weights(x, ~traversed, float(model.conf_mu)) if cfg.untraversed == "coverage"
                       else None)
        loss_trav = traversability_loss(pred, tau, confidence, cfg.reduction, cfg.untraversed, look_weight,
                                        neighbour_tau)
        if replayed is not None:  # remembered walked segments: traversed (tau > 0), at the tau they were walked with
            rows, rows_tau = (t.to(self.device) for t in replayed)
            loss_trav = loss_trav + traversability_loss(model(rows)[0], rows_tau, torch.ones_like(rows_tau),
                                                        cfg.reduction)
        loss_reco = reconstruction_loss(per_segment, traversed, cfg.reduction)
        loss = cfg.w_trav * loss_trav + cfg.w_reco * loss_reco

        published = model.published(pred.detach(), confidence)  # the threshold cuts what inference gives
        if cfg.threshold_rule == "otsu":  # every segment of the batch; Otsu reads no label, `traversed` is kept
            # only so that the window (and the checkpoint) holds one kind of entry whatever the rule
            self.roc_window.append((published.cpu().numpy(), traversed.cpu().numpy()))
        else:
            self.roc_window.append(roc_segments(published, traversed, confidence, tau, cfg.threshold_tau))
        scores, positive = map(np.concatenate, zip(*self.roc_window))
        threshold, reason = (otsu_threshold(scores) if cfg.threshold_rule == "otsu"
                             else roc_threshold(scores, positive, cfg.target_fpr))
        if threshold is not None:
            model.threshold.fill_(threshold)

        if not torch.isfinite(loss):  # one such update would make every weight NaN: skipped, the model kept
            self.non_finite_steps += 1
            return None
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.steps += 1
        return StepResult(
            step=self.steps,
            t=float(t),
            loss_total=loss.item(),
            loss_trav=loss_trav.item(),
            loss_reco=loss_reco.item(),
            threshold=model.threshold.item(),
            threshold_kept=threshold is None,
            threshold_reason=reason,
            n_nodes=len(nodes),
            n_segments=int(x.shape[0]),
            n_traversed=int(traversed.sum()),
            n_negatives=int((~traversed & (confidence < NEGATIVE_CONFIDENCE)).sum()),
            conf_mu=model.conf_mu.item(),
            conf_sigma=model.conf_sigma.item(),
        )

    def state_dict(self) -> dict:
        """Everything to resume bit for bit; loadable with torch.load(weights_only=True)."""
        return {
            "model": self.model.state_dict(),
            "model_config": self.model.describe(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "steps": self.steps,
            "roc_window": [{"scores": torch.from_numpy(s), "positive": torch.from_numpy(p)} for s, p in self.roc_window],
            "novelty_window": list(self.novelty_window),
            **({"memory": self.memory.state_dict()} if self.memory is not None else {}),
        }

    def load_state_dict(self, state: dict) -> None:
        if state["model_config"] != self.model.describe():
            raise ValueError(f"checkpoint model {state['model_config']} does not match {self.model.describe()}")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.steps = int(state["steps"])
        self.roc_window.clear()
        self.roc_window.extend((b["scores"].numpy(), b["positive"].numpy()) for b in state.get("roc_window", []))
        self.novelty_window.clear()
        self.novelty_window.extend(state.get("novelty_window", []))
        if self.memory is not None:
            self.memory.load_state_dict(state["memory"])


class WalkedMemory:
    """The walked segments seen in training, in the model's `memory` buffer, and the time of each one's node.

    Each traversed segment is offered once, the first time its node is sampled with that
    segment traversed; every one is kept until the memory is full. Then `keep` decides:

    - 'uniform': reservoir sampling (Vitter's algorithm R): the k-th segment offered is kept
      with probability size / k in place of a random one, so the memory is a uniform sample
      of everything walked: a terrain walked 1 % of the time holds 1 % of it.
    - 'coverage': a segment is kept in place of one of the two closest remembered segments
      unless it is itself at least that close to the memory. The memory then thins where
      the walked segments are densest and keeps the rare ones, so that its spacing, which
      sets how far a segment may lie from the memory and still count as walked-like, is
      about the same for every walked terrain, however long the drive and however little
      of it a terrain took. Each slot's distance to its nearest other slot is kept
      (`nearest`, `nearest_slot`) and updated as segments come and go: one search of all
      pairs when the memory first fills, then one row of distances an offer and a search
      again for the slots that had the replaced one as nearest (`benchmarks/training.py`).

    The times let a segment be compared with walked segments of other moments only (`distance`);
    each slot's tau, the one its segment was offered with, lets `sample` replay it in training
    (`learning.memory_replay`). With the model's `centre` the memory holds segments less their
    image's mean, and keeps each one's mean (`means`) so that `sample` replays the segment itself.
    """

    def __init__(self, model: TraversabilityModel, generator: torch.Generator, keep: str = "uniform"):
        if keep not in ("uniform", "coverage"):
            raise ValueError(f"memory_keep = {keep!r}: expected 'uniform' or 'coverage'")
        self.model, self.generator, self.keep = model, generator, keep
        size = model.memory.shape[0]
        self.times = torch.zeros(size, dtype=torch.float64)
        self.taus = torch.zeros(size)  # each slot's tau when it was offered (memory_replay)
        self.means = torch.zeros(size, model.memory.shape[1]) if model.centre else None  # each slot's image mean
        self.offered_count = 0  # walked segments offered so far
        self.offered: dict[int, torch.Tensor] = {}  # node id -> its segments already offered
        # 'coverage', once full: the distance of each slot to its nearest other slot, and that slot
        self.nearest = torch.empty(0)
        self.nearest_slot = torch.empty(0, dtype=torch.int64)

    def distance(self, x: torch.Tensor, nodes: Sequence[NodeLike], gap: float,
                 with_slot: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Distance of each row of x (the nodes' segments, in order) to the nearest remembered segment
        at least `gap` seconds from its node's time, and with `with_slot` that segment's slot."""
        times = self.times[: int(self.model.memory_count)]
        excluded = []
        start = 0
        for node in nodes:  # a batch holds a few nodes: the memories to leave out are found per node
            n = len(node.labels)
            near = torch.nonzero((times - float(node.t)).abs() < gap).flatten()
            if gap > 0 and len(near):
                excluded.append((torch.arange(start, start + n, device=x.device), near.to(x.device)))
            start += n
        return self.model.nearest(x.detach(), excluded, with_slot)

    @torch.no_grad()
    def offer(self, nodes: Sequence[NodeLike], x: torch.Tensor, tau: torch.Tensor,
              means: torch.Tensor | None = None) -> None:
        """Offer the batch's traversed segments (tau > 0) that were not offered before (x, tau: the batch's rows;
        with `centre`, x less `means`, each row's image mean)."""
        traversed, tau = (tau > 0).cpu(), tau.cpu()
        start = 0
        for node in nodes:
            n = len(node.labels)
            walked = traversed[start:start + n]
            seen = self.offered.get(node.id)
            new = walked if seen is None else walked & ~seen
            self.offered[node.id] = walked if seen is None else seen | walked
            for row in (torch.nonzero(new).flatten() + start).tolist():
                self._keep(x[row].detach(), float(node.t), float(tau[row]), None if means is None else means[row])
            start += n

    def sample(self, k: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        """k remembered walked segments drawn uniformly (with replacement) and their taus; None while empty."""
        count = int(self.model.memory_count)
        if not count:
            return None
        slots = torch.randint(count, (k,), generator=self.generator)
        rows = self.model.memory[slots.to(self.model.memory.device)]
        if self.means is not None:  # the segments as walked, not centred: the network sees them so
            rows = rows + self.means[slots].to(rows.device)
        return rows, self.taus[slots]

    def _keep(self, row: torch.Tensor, t: float, tau: float, mean: torch.Tensor | None = None) -> None:
        memory, size = self.model.memory, self.model.memory.shape[0]
        self.offered_count += 1
        count = int(self.model.memory_count)
        if count < size:
            slot = count
            self.model.memory_count += 1
        elif self.keep == "uniform":
            slot = int(torch.randint(self.offered_count, (1,), generator=self.generator))
            if slot >= size:
                return
        else:
            distances = self._distances(row[None])[0]  # to every slot: decides, then updates the neighbours
            redundant = self._redundant_slot(distances)
            if redundant is None:
                return
            slot = redundant
        memory[slot] = row
        self.times[slot], self.taus[slot] = t, tau
        if self.means is not None and mean is not None:
            self.means[slot] = mean.detach().cpu()
        if self.keep == "coverage" and count == size:
            self._update_nearest(slot, distances)

    def _distances(self, rows: torch.Tensor) -> torch.Tensor:
        """Euclidean distances of rows (k x E) to every slot (k x size), on the CPU."""
        memory = self.model.memory
        # the direct kernel: the matrix-product form is not faster at one row and is less exact
        return torch.cdist(rows.to(memory.device), memory, compute_mode="donot_use_mm_for_euclid_dist").cpu()

    def _redundant_slot(self, distances: torch.Tensor) -> int | None:
        """The slot a row at these distances replaces (one of the closest remembered pair), or None: the row
        is the more redundant."""
        if not len(self.nearest):  # just filled: every slot's nearest other slot, once, 512 slots at a time
            memory, found = self.model.memory, []
            for start in range(0, len(memory), 512):
                block = self._distances(memory[start:start + 512])
                block[torch.arange(len(block)), torch.arange(start, start + len(block))] = float("inf")
                found.append(block.min(dim=1))
            self.nearest = torch.cat([values for values, _ in found])
            self.nearest_slot = torch.cat([slots for _, slots in found])
        slot = int(torch.argmin(self.nearest))
        return None if float(distances.min()) <= float(self.nearest[slot]) else slot

    def _update_nearest(self, slot: int, distances: torch.Tensor) -> None:
        """Slot's new segment, at these distances from the slots before it came: its own nearest slot, the slots
        it is now nearest to, and those that lost theirs (searched again, all at once)."""
        distances = distances.clone()
        distances[slot] = float("inf")
        orphans = self.nearest_slot == slot
        closer = distances < self.nearest
        self.nearest[closer], self.nearest_slot[closer] = distances[closer], slot
        self.nearest[slot], self.nearest_slot[slot] = distances.min(dim=0)
        lost = torch.nonzero(orphans & ~closer).flatten()
        lost = lost[lost != slot]
        if len(lost):
            again = self._distances(self.model.memory[lost])
            again[torch.arange(len(lost)), lost] = float("inf")
            self.nearest[lost], self.nearest_slot[lost] = again.min(dim=1)

    def state_dict(self) -> dict:
        ids = sorted(self.offered)
        return {"times": self.times.clone(), "taus": self.taus.clone(), "offered_count": self.offered_count,
                "offered_ids": torch.tensor(ids, dtype=torch.int64),
                "offered": [self.offered[i].clone() for i in ids],
                "nearest": self.nearest.clone(), "nearest_slot": self.nearest_slot.clone(),
                **({"means": self.means.clone()} if self.means is not None else {})}

    def load_state_dict(self, state: dict) -> None:
        self.times = state["times"].clone()
        self.taus = state.get("taus", torch.ones_like(self.times, dtype=torch.float32)).clone()  # older: walked = 1
        self.offered_count = int(state["offered_count"])
        self.offered = {int(i): m.clone() for i, m in zip(state["offered_ids"].tolist(), state["offered"])}
        self.nearest = state.get("nearest", torch.empty(0)).clone()
        self.nearest_slot = state.get("nearest_slot", torch.empty(0, dtype=torch.int64)).clone()
        if self.means is not None:
            self.means = state["means"].clone()
