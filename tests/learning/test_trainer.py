"""Losses, confidence, threshold and trainer of SPEC section 4, on hand-computed numbers."""

from __future__ import annotations

import io
import math
import warnings
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from wvn_plugins.config import LearningConfig
from wvn_plugins.learning.trainer import (Trainer, look_weights, otsu_threshold, reconstruction_loss, roc_segments, roc_threshold,
                                         select_threshold, traversability_loss)
from wvn_plugins.core.model import TraversabilityModel


@dataclass
class Node:
    embeddings: torch.Tensor
    labels: torch.Tensor
    id: int = 0
    t: float = 0.0


def model_with(kind: str, mu: float, sigma: float, k_sigma: float) -> TraversabilityModel:
    model = TraversabilityModel(4, confidence=kind, k_sigma=k_sigma)
    model.conf_mu.fill_(mu)
    model.conf_sigma.fill_(sigma)
    return model


def random_nodes(n: int, dim: int = 16, segments: int = 12, seed: int = 0) -> list[Node]:
    g = torch.Generator().manual_seed(seed)
    nodes = []
    for i in range(n):
        labels = torch.zeros(segments)
        labels[: segments // 3] = torch.rand(segments // 3, generator=g) * 0.9 + 0.1
        nodes.append(Node(torch.randn(segments, dim, generator=g), labels, id=i, t=0.5 * i))
    return nodes


# --- losses -------------------------------------------------------------------------


def test_traversability_loss_the_papers_three_cases():
    # traversed (0.8 vs 0.9; 0.3 vs 0.5); untraversed unlike positives (c = 0);
    # untraversed like positives (c = 1)
    pred = torch.tensor([0.8, 0.5, 0.6, 0.3], requires_grad=True)
    tau = torch.tensor([0.9, 0.0, 0.0, 0.5])
    conf = torch.tensor([0.2, 0.0, 1.0, 0.7], requires_grad=True)  # c of traversed is unused
    per_segment = traversability_loss(pred, tau, conf, "none")
    assert per_segment.tolist() == pytest.approx([0.01, 0.25, 0.0, 0.04])
    assert traversability_loss(pred, tau, conf, "sum").item() == pytest.approx(0.30)
    assert traversability_loss(pred, tau, conf, "mean").item() == pytest.approx(0.075)

    traversability_loss(pred, tau, conf, "sum").backward()
    # d/df: 2 (f - tau) traversed; 2 (1 - c) f untraversed -> pushed to 0, or left alone
    assert pred.grad.tolist() == pytest.approx([-0.2, 1.0, 0.0, -0.4])
    assert conf.grad is None  # c is detached: the confidence is no training target


def test_traversability_loss_weights_untraversed_by_one_minus_confidence():
    pred = torch.tensor([0.5, 0.5])
    tau = torch.zeros(2)
    assert traversability_loss(pred, tau, torch.tensor([0.25, 0.75]), "none").tolist() == pytest.approx(
        [0.75 * 0.25, 0.25 * 0.25]
    )


def test_nonnegative_untraversed_loss_subtracts_the_walkable_share_and_stops_at_zero():
    # one walked segment (f 0.8, tau 1) and two untraversed (f 0.5, 0.1): mean_U f^2 = 0.13, mean_P f^2 = 0.64
    tau = torch.tensor([1.0, 0.0, 0.0])
    unsure = torch.tensor([0.0, 0.25, 0.15])  # prior pi = mean_U c = 0.2: 0.13 - 0.128 = 0.002 left to push
    pred = torch.tensor([0.8, 0.5, 0.1], requires_grad=True)
    loss = traversability_loss(pred, tau, unsure, "sum", "nonnegative")
    assert loss.item() == pytest.approx(0.04 + 2 * 0.002)
    assert traversability_loss(pred, tau, unsure, "mean", "nonnegative").item() == pytest.approx((0.04 + 0.004) / 3)
    loss.backward()
    # d/df: walked 2 (f - 1) - N_U 2 pi f / N_P (the walkable share's push, subtracted); untraversed 2 f
    # each, whatever its own c
    assert pred.grad.tolist() == pytest.approx([-0.4 - 2 * 2 * 0.2 * 0.8, 1.0, 0.2])

    familiar = torch.tensor([0.0, 1.0, 0.5])  # pi = 0.75: 0.13 < 0.48, already far enough below: no push
    pred.grad = None
    traversability_loss(pred, tau, familiar, "sum", "nonnegative").backward()
    assert pred.grad.tolist() == pytest.approx([-0.4, 0.0, 0.0])
    # with every c = 0 it is the paper's loss
    assert traversability_loss(pred, tau, torch.zeros(3), "sum", "nonnegative").item() == pytest.approx(
        traversability_loss(pred, tau, torch.zeros(3), "sum").item())
    with pytest.raises(ValueError, match="'weighted', 'coverage', 'propagate' or 'nonnegative'"):
        traversability_loss(pred, tau, unsure, "sum", "pu")
    with pytest.raises(ValueError, match="expected 'sum' or 'mean'"):
        traversability_loss(pred, tau, unsure, "none", "nonnegative")


def test_propagate_pulls_familiar_untraversed_ground_towards_its_nearest_walked_tau():
    # walked (tau 0.8), then untraversed: familiar (c 1) beside walked mud (tau_nn 0.2), half familiar beside
    # walked grass (tau_nn 0.9), unfamiliar (c 0)
    pred = torch.tensor([0.6, 0.5, 0.5, 0.5], requires_grad=True)
    tau, c = torch.tensor([0.8, 0.0, 0.0, 0.0]), torch.tensor([1.0, 1.0, 0.5, 0.0])
    neighbour = torch.tensor([0.0, 0.2, 0.9, 0.7])  # a traversed segment's own neighbour is never read
    per_segment = traversability_loss(pred, tau, c, "none", "propagate", neighbour_tau=neighbour)
    assert per_segment.tolist() == pytest.approx([0.04, 0.09, 0.5 * 0.16 + 0.5 * 0.25, 0.25])
    traversability_loss(pred, tau, c, "sum", "propagate", neighbour_tau=neighbour).backward()
    # d/df 2 (f - c tau_nn) for the untraversed: each pulled to c tau_nn, the unfamiliar one to 0 as in the paper
    assert pred.grad.tolist() == pytest.approx([-0.4, 2 * (0.5 - 0.2), 2 * (0.5 - 0.45), 1.0])
    unfamiliar = torch.tensor([1.0, 0.0, 0.0, 0.0])
    assert traversability_loss(pred, tau, unfamiliar, "sum", "propagate", neighbour_tau=neighbour).item() == \
        pytest.approx(traversability_loss(pred, tau, unfamiliar, "sum").item())
    with pytest.raises(ValueError, match="needs neighbour_tau"):
        traversability_loss(pred, tau, c, "sum", "propagate")
    with pytest.raises(ValueError, match="untraversed 'propagate' needs novelty 'nearest'"):
        LearningConfig(untraversed="propagate")


def test_a_step_whose_loss_is_not_finite_is_skipped_and_the_model_kept():
    trainer = Trainer(16, LearningConfig(min_valid_nodes=0))
    nodes = random_nodes(6)
    assert trainer.step(nodes) is not None
    before = {k: v.clone() for k, v in trainer.model.named_parameters()}
    broken = [Node(n.embeddings.clone(), n.labels, n.id, n.t) for n in nodes]
    for n in broken:
        n.embeddings[0, 0] = float("inf")  # in every node: whatever the batch, its loss is not finite
    assert trainer.step(broken) is None
    assert trainer.non_finite_steps == 1 and trainer.steps == 1
    # the weights as they were (the confidence's statistics take the batch's finite novelty, as always)
    assert all(torch.equal(before[k], p) for k, p in trainer.model.named_parameters())
    assert trainer.step(nodes) is not None and trainer.steps == 2  # and it learns on from there
    assert all(torch.isfinite(p).all() for p in trainer.model.parameters())


def test_look_weights_count_each_look_among_the_untraversed_about_once():
    # three untraversed rows that look alike, one alone, one traversed row beside them
    x = torch.tensor([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [5.0, 5.0], [0.05, 0.05]])
    untraversed = torch.tensor([True, True, True, True, False])
    weight = look_weights(x, untraversed, radius=0.5)
    # rarity 1/3, 1/3, 1/3, 1 (mean 1/2): the three share what the lone one gets; the traversed row is untouched
    assert weight.tolist() == pytest.approx([2 / 3, 2 / 3, 2 / 3, 2.0, 1.0])
    assert weight[untraversed].mean().item() == pytest.approx(1.0)
    # a radius below every distance: each row alone, every weight 1 (the paper's loss); rows on top of each
    # other are alike at radius 0 (the diagonal is exactly 0 whatever cdist's rounding)
    assert look_weights(x, untraversed, radius=0.01).tolist() == pytest.approx([1.0] * 5)
    same = torch.ones(40, 3)
    assert look_weights(same, torch.ones(40, dtype=torch.bool), radius=0.0).tolist() == pytest.approx([1.0] * 40)

    pred, tau, c = torch.tensor([0.5, 0.5, 0.5, 0.5, 0.9]), torch.tensor([0.0, 0, 0, 0, 1.0]), torch.zeros(5)
    per_segment = traversability_loss(pred, tau, c, "none", "coverage", weight)
    assert per_segment.tolist() == pytest.approx([0.25 * 2 / 3] * 3 + [0.5, 0.01])


def test_coverage_untraversed_needs_nearest_novelty_and_says_how_to_set_it():
    assert LearningConfig(untraversed="coverage", **NEAREST).untraversed == "coverage"
    with pytest.raises(ValueError, match="untraversed 'coverage' needs novelty 'nearest'.*'reconstruction'"):
        LearningConfig(untraversed="coverage")


def test_reconstruction_loss_counts_traversed_segments_only():
    x = torch.tensor([[1.0, 2.0], [0.0, 0.0], [3.0, 1.0]])
    reco = torch.tensor([[0.0, 2.0], [1.0, 1.0], [3.0, 3.0]])
    per_segment = TraversabilityModel.reconstruction_loss(x, reco)
    assert per_segment.tolist() == pytest.approx([0.5, 1.0, 2.0])  # MSE over the E = 2 channels
    traversed = torch.tensor([True, False, True])
    assert reconstruction_loss(per_segment, traversed, "sum").item() == pytest.approx(2.5)
    assert reconstruction_loss(per_segment, traversed, "mean").item() == pytest.approx(1.25)


def test_total_loss_is_the_weighted_sum():
    trainer = Trainer(16, LearningConfig(w_trav=0.03, w_reco=0.5, min_valid_nodes=0))
    r = trainer.step(random_nodes(3))
    assert r.loss_total == pytest.approx(0.03 * r.loss_trav + 0.5 * r.loss_reco, rel=1e-6)


# --- confidence ---------------------------------------------------------------------


def test_fit_confidence_uses_the_papers_population_sigma():
    model = TraversabilityModel(4)
    model.fit_confidence(torch.tensor([1.0, 2.0, 3.0, 4.0]))
    assert model.conf_mu.item() == pytest.approx(2.5)
    assert model.conf_sigma.item() == pytest.approx(math.sqrt(1.25))


def test_gaussian_confidence_by_hand():
    model = model_with("gaussian", mu=1.0, sigma=0.5, k_sigma=2.0)  # sigma k = 1
    c = model.confidence(torch.tensor([0.5, 1.0, 2.0, 3.0]))
    assert c.tolist() == pytest.approx([1.0, 1.0, math.exp(-0.5), math.exp(-2.0)])


def test_linear_confidence_matches_the_release_ramp():
    # ramp from lo = mu + (k - 1) sigma = 1.5 (c = 1) to hi = mu + (k + 1) sigma = 2.5 (c = 0)
    model = model_with("linear", mu=1.0, sigma=0.5, k_sigma=2.0)
    c = model.confidence(torch.tensor([0.0, 1.5, 2.0, 2.25, 2.5, 3.0]))
    assert c.tolist() == pytest.approx([1.0, 1.0, 0.5, 0.25, 0.0, 0.0])
    # the release's default k = 0.5: lo = max(0.2 - 0.25, 0) = 0, hi = 0.2 + 0.75 = 0.95
    model = model_with("linear", mu=0.2, sigma=0.5, k_sigma=0.5)
    c = model.confidence(torch.tensor([0.0, 0.475, 0.95]))
    assert c.tolist() == pytest.approx([1.0, 0.5, 0.0])


@pytest.mark.parametrize("kind", ["gaussian", "linear"])
def test_confidence_with_zero_sigma_is_a_step_at_mu(kind):
    model = model_with(kind, mu=1.0, sigma=0.0, k_sigma=2.0)
    assert model.confidence(torch.tensor([0.5, 1.0, 1.001])).tolist() == [1.0, 1.0, 0.0]


def test_unknown_confidence_kind_is_rejected():
    with pytest.raises(ValueError, match="gaussian, linear"):
        TraversabilityModel(4, confidence="kalman")


# --- threshold ----------------------------------------------------------------------


def threshold_case():
    pos = [0.9, 0.8, 0.7, 0.55]
    neg = [0.75, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.05, 0.02, 0.01]
    # last: untraversed but confident (like positives) -> neither class; it would be the top negative
    scores = torch.tensor(pos + neg + [0.95])
    traversed = torch.tensor([True] * 4 + [False] * 11)
    confidence = torch.tensor([1.0] * 4 + [0.1] * 10 + [0.9])
    return scores, traversed, confidence


@pytest.mark.parametrize(
    "target, expected",
    [
        (0.05, 0.75),  # FPR 1/10 first reached at 0.75
        (0.1, 0.75),  # exactly 1/10: reached, not passed
        (0.15, 0.6),  # 0.75 gives 0.1 < 0.15; 0.6 gives 0.2
        (0.2, 0.6),
        (0.3, 0.5),
        (0.9, 0.02),
        (0.95, 0.01),  # 9/10 at 0.02 < 0.95; 0.01 gives 1.0
    ],
)
def test_threshold_on_a_hand_made_roc(target, expected):
    threshold, reason = select_threshold(*threshold_case(), target_fpr=target)
    assert reason is None
    assert threshold == pytest.approx(expected)


def test_threshold_tau_makes_poorly_tracked_walked_segments_negatives():
    # walked ground (tau 0.9) scores 0.85-0.95, walked mud (tau 0.2) 0.2-0.35, sure negatives 0.0-0.05
    scores = torch.tensor([0.95, 0.9, 0.85, 0.35, 0.3, 0.25, 0.2, 0.05, 0.03, 0.01, 0.0])
    tau = torch.tensor([0.9, 0.9, 0.9, 0.2, 0.2, 0.2, 0.2, 0, 0, 0, 0])
    traversed = tau > 0
    confidence = torch.where(traversed, 1.0, 0.1)
    paper, _ = roc_threshold(*roc_segments(scores, traversed, confidence), target_fpr=0.15)
    assert paper == pytest.approx(0.05)  # the top sure negative: the mud is above it, "traversable"
    s, positive = roc_segments(scores, traversed, confidence, tau, min_tau=0.5)
    assert positive.tolist() == [True] * 3 + [False] * 8  # the mud joins the negatives
    firm, _ = roc_threshold(s, positive, target_fpr=0.15)
    assert firm == pytest.approx(0.3)  # 2 of 8 negatives at or above it: the mud is mostly below
    assert min(scores[:3]) > firm


def test_trainer_with_threshold_tau_puts_the_threshold_between_firm_and_poor_ground():
    g = torch.Generator().manual_seed(0)
    centres = 3 * torch.eye(8)
    nodes = []
    for i in range(60):  # firm ground walked (tau 0.95), mud walked (tau 0.15), never-walked obstacles
        x = torch.cat([centres[k] + 0.3 * torch.randn(m, 8, generator=g) for k, m in ((0, 10), (1, 4), (2, 6))])
        nodes.append(Node(x, torch.cat([torch.full((10,), 0.95), torch.full((4,), 0.15), torch.zeros(6)]),
                          id=i, t=0.5 * i))
    probes = [centres[k] + 0.3 * torch.randn(200, 8, generator=g) for k in range(3)]
    thresholds = {}
    for min_tau in (None, 0.5):
        trainer = Trainer(8, LearningConfig(seed=0, threshold_window=20, threshold_tau=min_tau, **NEAREST))
        train(trainer, nodes, 300)
        ground, mud, _ = (trainer.model.score(x)[0] for x in probes)
        thresholds[min_tau] = threshold = trainer.model.threshold.item()
        share_mud_below = (mud < threshold).float().mean().item()
        assert (ground >= threshold).float().mean().item() > 0.95
        if min_tau is None:
            assert share_mud_below < 0.1  # walked, so a positive: above the threshold
        else:
            assert share_mud_below > 0.6  # 15 % of the negatives may be above it: most of them mud
    assert thresholds[0.5] > thresholds[None]


def test_threshold_without_negatives_or_positives_gives_a_reason():
    scores, traversed, _ = threshold_case()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert select_threshold(scores, traversed, torch.ones(15), 0.15) == (
            None,
            "no untraversed segment with confidence < 0.5 in the batch",
        )
        assert select_threshold(scores, torch.zeros(15, dtype=torch.bool), torch.zeros(15), 0.15) == (
            None,
            "no traversed segment in the batch",
        )


def test_one_class_batch_keeps_the_last_threshold_without_warnings():
    trainer = Trainer(16, LearningConfig(min_valid_nodes=0))
    first = trainer.step(random_nodes(8))
    assert not first.threshold_kept and first.threshold != 0.5
    everything_traversed = [Node(n.embeddings, torch.full_like(n.labels, 0.7)) for n in random_nodes(8, seed=1)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = trainer.step(everything_traversed)
    assert r.threshold_kept and r.n_negatives == 0
    assert "no untraversed segment" in r.threshold_reason
    assert r.threshold == first.threshold == trainer.model.threshold.item()
    assert math.isfinite(r.loss_total)


# --- trainer ------------------------------------------------------------------------


def test_training_waits_for_more_than_min_valid_nodes():
    trainer = Trainer(16, LearningConfig(min_valid_nodes=5))
    nodes = random_nodes(6)
    assert trainer.step(nodes[:5]) is None and trainer.steps == 0
    r = trainer.step(nodes)
    assert r.step == 1 and r.n_nodes == 6 and r.n_segments == 6 * 12  # fewer nodes than batch_nodes: all


def test_batch_samples_batch_nodes_distinct_nodes():
    trainer = Trainer(4, LearningConfig(batch_nodes=3, min_valid_nodes=0))
    # node i has 2**i segments: a batch's size has three bits set iff its three nodes differ
    nodes = [Node(torch.randn(2**i, 4), torch.ones(2**i)) for i in range(8)]
    seen = 0
    for _ in range(30):
        r = trainer.step(nodes)
        assert r.n_nodes == 3 and r.n_segments.bit_count() == 3
        seen |= r.n_segments
    assert seen == 2**8 - 1  # every node gets drawn


def test_step_updates_the_models_confidence_statistics():
    trainer = Trainer(16, LearningConfig(min_valid_nodes=0))
    nodes = random_nodes(2)
    r = trainer.step(nodes)
    x = torch.cat([n.embeddings for n in nodes])
    traversed = torch.cat([n.labels for n in nodes]) > 0
    assert r.n_traversed == int(traversed.sum())
    assert r.conf_mu == trainer.model.conf_mu.item() and r.conf_sigma == trainer.model.conf_sigma.item()
    assert r.conf_mu > 0 and r.conf_sigma > 0
    # sampling order differs from `nodes`, but mu and sigma do not depend on the order
    with torch.no_grad():
        fresh = Trainer(16, LearningConfig(min_valid_nodes=0)).model
        losses = fresh.reconstruction_loss(x, fresh(x)[1])[traversed]
    assert r.conf_mu == pytest.approx(losses.mean().item(), rel=1e-5)


def test_wrong_embedding_size_is_reported():
    trainer = Trainer(8, LearningConfig(min_valid_nodes=0))
    with pytest.raises(ValueError, match="expected N x 8"):
        trainer.step(random_nodes(2, dim=16))


def train(trainer: Trainer, nodes, steps: int):
    return [trainer.step(nodes, t=0.1 * i) for i in range(steps)]


def resumed(trainer: Trainer, dim: int, config: LearningConfig) -> Trainer:
    """A new trainer loaded from `trainer`'s checkpoint, written and read as a file would be."""
    buffer = io.BytesIO()
    torch.save(trainer.state_dict(), buffer)
    buffer.seek(0)
    out = Trainer(dim, config)
    out.load_state_dict(torch.load(buffer, weights_only=True))
    return out


def assert_same_state(a: Trainer, b: Trainer):
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        assert torch.equal(sa[key], sb[key]), key


def test_same_seed_same_model_bit_for_bit():
    nodes = random_nodes(12)
    a, b = Trainer(16, LearningConfig(seed=3)), Trainer(16, LearningConfig(seed=3))
    ra, rb = train(a, nodes, 30), train(b, nodes, 30)
    assert ra == rb
    assert_same_state(a, b)
    other = Trainer(16, LearningConfig(seed=4))
    train(other, nodes, 30)
    assert not torch.equal(other.model.trav_head.weight, a.model.trav_head.weight)


@pytest.mark.parametrize("weight_decay", [0.0, 2.0])
def test_resume_from_checkpoint_equals_training_straight_through(weight_decay):
    nodes = random_nodes(12)  # more than batch_nodes: the sampler's state matters
    config = LearningConfig(seed=1, weight_decay=weight_decay)
    straight = Trainer(16, config)
    train(straight, nodes, 20)

    first = Trainer(16, config)
    train(first, nodes, 10)
    again = resumed(first, 16, config)
    assert again.steps == 10
    last = train(again, nodes, 10)[-1]
    assert last.step == 20
    assert_same_state(again, straight)
    for p, q in zip(again.optimizer.state.values(), straight.optimizer.state.values()):
        assert all(torch.equal(p[k], q[k]) for k in p)


def test_checkpoint_of_another_model_shape_is_refused():
    state = Trainer(16, LearningConfig(hidden=[64, 8])).state_dict()
    with pytest.raises(ValueError, match="does not match"):
        Trainer(16, LearningConfig()).load_state_dict(state)


@pytest.mark.parametrize("kind, reduction", [("gaussian", "sum"), ("linear", "sum"), ("gaussian", "mean")])
def test_learns_a_traversed_cluster_and_flags_the_other_as_unknown(kind, reduction):
    dim, noise = 32, 0.2
    g = torch.Generator().manual_seed(0)
    centre_a, centre_b = torch.randn(dim, generator=g), torch.randn(dim, generator=g)

    def sample(centre, n):
        return centre + noise * torch.randn(n, dim, generator=g)

    # 10 segments of A (8 walked on with tau = 0.9, 2 not) and 10 of B (never walked on)
    labels = torch.cat([torch.full((8,), 0.9), torch.zeros(12)])
    nodes = [Node(torch.cat([sample(centre_a, 10), sample(centre_b, 10)]), labels) for _ in range(12)]
    trainer = Trainer(dim, LearningConfig(confidence=kind, reduction=reduction))
    last = train(trainer, nodes, 300)[-1]
    assert not last.threshold_kept

    model = trainer.model
    trav_a, conf_a = model.score(sample(centre_a, 500))
    trav_b, conf_b = model.score(sample(centre_b, 500))
    threshold = model.threshold.item()
    assert (trav_a > threshold).all()
    assert trav_a.median().item() == pytest.approx(0.9, abs=0.1)
    # the threshold lets ~target_fpr of the negatives through, so B lies below it only mostly
    assert trav_b.median().item() < threshold
    assert (trav_b < threshold).float().mean().item() > 0.7
    assert conf_a.median().item() > 0.9
    assert conf_b.max().item() < 0.01


# --- threshold over the latest batches (learning.threshold_window) -------------------


def test_roc_threshold_over_pooled_batches_differs_from_each_batch_alone():
    # batch A: positives 0.9, 0.8; negatives 0.6, 0.5, 0.1, 0.1 -> FPR 1/4 at 0.6
    # batch B: positive 0.9; negatives 0.4, 0.2, 0.05, 0.05 -> FPR 1/4 at 0.4
    # pooled: 8 negatives, FPR 1/8 < 0.15 at 0.6, 2/8 at 0.5
    a = (np.array([0.9, 0.8, 0.6, 0.5, 0.1, 0.1]), np.array([True, True, False, False, False, False]))
    b = (np.array([0.9, 0.4, 0.2, 0.05, 0.05]), np.array([True, False, False, False, False]))
    assert roc_threshold(*a, 0.15) == (pytest.approx(0.6), None)
    assert roc_threshold(*b, 0.15) == (pytest.approx(0.4), None)
    assert roc_threshold(*map(np.concatenate, zip(a, b)), 0.15) == (pytest.approx(0.5), None)


@pytest.mark.parametrize("seed", range(6))
def test_roc_threshold_is_the_first_point_of_scikit_learns_roc_at_the_target_fpr(seed):
    from sklearn.metrics import roc_curve

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 3000))
    # scores on a grid, so some tie (positives among them); float32 as the trainer's
    scores = (rng.integers(0, [10, 400, 2**20][seed % 3], n) / 400).astype(np.float32)
    positive = rng.random(n) < rng.uniform(0.2, 0.9)
    positive[:2] = [True, False]
    for target in (0.01, 0.15, 0.25, 1 / 3, 0.5, 0.99):
        fpr, _, thresholds = roc_curve(positive, scores, drop_intermediate=False)
        expected = float(thresholds[int(np.argmax(fpr >= target))])
        assert roc_threshold(scores, positive, target) == (expected, None)


def test_threshold_window_keeps_the_negatives_of_the_latest_batches_only():
    everything_traversed = [Node(n.embeddings, torch.full_like(n.labels, 0.7)) for n in random_nodes(8, seed=1)]
    spec = Trainer(16, LearningConfig(min_valid_nodes=0))
    pooled = Trainer(16, LearningConfig(min_valid_nodes=0, threshold_window=2))
    first = [t.step(random_nodes(8)) for t in (spec, pooled)]
    assert first[0].threshold == first[1].threshold  # one batch: the same ROC
    second = [t.step(everything_traversed) for t in (spec, pooled)]
    assert second[0].threshold_kept  # SPEC: this batch has no negatives
    assert not second[1].threshold_kept and second[1].threshold == first[1].threshold  # the first batch's count
    third = pooled.step(everything_traversed)
    assert third.threshold_kept and len(pooled.roc_window) == 2  # the first batch has left the window


@pytest.mark.parametrize("rule", ["roc", "otsu"])
def test_resume_with_a_threshold_window_equals_training_straight_through(rule):
    nodes = random_nodes(12)
    config = LearningConfig(seed=1, threshold_window=5, threshold_rule=rule)
    straight = Trainer(16, config)
    expected = train(straight, nodes, 14)
    first = Trainer(16, config)
    train(first, nodes, 7)
    again = resumed(first, 16, config)
    assert [r.threshold for r in train(again, nodes, 7)] == [r.threshold for r in expected[7:]]
    assert_same_state(again, straight)


def test_otsu_threshold_splits_the_scores_where_the_two_groups_part():
    rng = np.random.default_rng(0)
    for high_share in (0.5, 0.1, 0.9):  # how many score high does not move the cut out of the gap
        n_high = int(2000 * high_share)
        low, high = rng.normal(0.1, 0.04, 2000 - n_high), rng.normal(0.8, 0.05, n_high)
        scores = np.concatenate([low, high]).astype(np.float32)
        threshold, reason = otsu_threshold(scores)
        # in the gap but for a tail (every cut in an empty gap splits alike; scikit-image takes the lowest)
        assert reason is None and (low >= threshold).mean() < 0.01 and (high < threshold).mean() < 0.01
        # the between-class variance is largest there, by brute force over the cuts between sorted scores
        ordered = np.sort(scores)
        cuts = (ordered[1:] + ordered[:-1]) / 2

        def between(cut):
            w = (scores >= cut).mean()
            return w * (1 - w) * (scores[scores >= cut].mean() - scores[scores < cut].mean()) ** 2
        assert between(threshold) > 0.99 * max(between(c) for c in cuts[::10])
    assert otsu_threshold(np.array([], dtype=np.float32)) == (None, "no segment in the batch")
    assert otsu_threshold(np.array([0.2, np.nan], dtype=np.float32)) == (None, "non-finite traversability scores")
    assert otsu_threshold(np.full(5, 0.3, dtype=np.float32)) == (None, "every score is 0.3: nothing to split")


def test_otsu_threshold_keeps_walked_and_familiar_ground_above_it_and_the_unfamiliar_below():
    # A walked in every node, B (A's look) seen unwalked and pulled up with propagate, C never walked
    g = torch.Generator().manual_seed(0)
    centres = 3 * torch.eye(8)
    nodes = []
    for i in range(60):
        x = torch.cat([centres[0] + 0.3 * torch.randn(6, 8, generator=g),
                       centres[0] + 0.3 * torch.randn(10, 8, generator=g),
                       centres[2] + 0.3 * torch.randn(6, 8, generator=g)])
        nodes.append(Node(x, torch.cat([torch.full((6,), 0.95), torch.zeros(16)]), id=i, t=0.5 * i))
    trainer = Trainer(8, LearningConfig(seed=0, threshold_window=20, threshold_rule="otsu", untraversed="propagate",
                                        **NEAREST))
    results = train(trainer, nodes, 300)
    assert not results[-1].threshold_kept
    threshold = trainer.model.threshold.item()
    ground, obstacle = (trainer.model.score(centres[k] + 0.3 * torch.randn(300, 8, generator=g))[0] for k in (0, 2))
    assert (ground >= threshold).float().mean() > 0.95 and (obstacle < threshold).float().mean() > 0.95
    with pytest.raises(ValueError, match="threshold_rule"):
        LearningConfig(threshold_rule="mean")


# --- nearest novelty, confidence window and quantile (docs/learning.md) ----------------


NEAREST = dict(novelty="nearest", memory_size=64, memory_gap=1.0)


def test_nearest_distance_is_the_brute_force_minimum_without_the_excluded_pairs():
    g = torch.Generator().manual_seed(0)
    model = TraversabilityModel(6, novelty="nearest", memory_size=50)
    assert torch.isinf(model.nearest_distance(torch.randn(3, 6, generator=g))).all()  # nothing remembered yet
    model.memory[:40] = torch.randn(40, 6, generator=g)
    model.memory_count.fill_(40)
    x = torch.randn(9000, 6, generator=g)  # more rows than one chunk
    expected = torch.cdist(x, model.memory[:40]).min(dim=1).values
    assert torch.allclose(model.nearest_distance(x), expected, atol=1e-4)
    excluded = [(torch.arange(9000), torch.arange(20)),  # blocks across the chunks' border
                (torch.tensor([5]), torch.arange(40))]  # row 5 has nothing left to compare with
    got = model.nearest_distance(x, excluded)
    assert torch.allclose(got[6:], torch.cdist(x[6:], model.memory[20:40]).min(dim=1).values, atol=1e-4)
    assert torch.isinf(got[5])
    # the slots (`untraversed: propagate` reads their taus), in every chunk, the excluded ones never among them
    distance, slots = model.nearest(x, excluded, with_slot=True)
    assert torch.equal(distance, got)
    brute = torch.cdist(x[6:], model.memory[20:40]).argmin(dim=1) + 20
    assert (slots[6:] == brute).float().mean() > 0.999  # ties within rounding may pick another slot
    assert (slots[6:] >= 20).all()


def test_walked_memory_offers_each_traversed_segment_once_and_samples_them_uniformly():
    # 200 nodes x 10 walked segments into 400 slots, every node sampled many times
    dim = 4
    nodes = [Node(torch.full((12, dim), float(i)), torch.cat([torch.ones(10), torch.zeros(2)]), id=i, t=float(i))
             for i in range(200)]
    trainer = Trainer(dim, LearningConfig(min_valid_nodes=0, batch_nodes=8, **{**NEAREST, "memory_size": 400}))
    for step in range(1000):  # nodes become valid over time, as in a mission; then all are drawn often
        trainer.step(nodes[: 10 + step // 3], t=float(step))
    memory = trainer.memory
    assert memory.offered_count == 2000  # every walked segment exactly once, however often its node was drawn
    assert int(trainer.model.memory_count) == 400
    remembered = trainer.model.memory[:, 0].long()
    # each remembered row is a walked segment of its node, stamped with that node's time
    assert torch.equal(memory.times, remembered.double())
    early = (remembered < 100).float().mean().item()
    assert 0.4 < early < 0.6  # the first half of the walked segments holds about half of the memory


def test_a_coverage_memory_keeps_a_rarely_walked_terrain_that_a_uniform_one_thins_out():
    # terrain A walked in every node (10 segments), B in one node of twenty (1 segment): 1/201 of the walked
    dim, g = 4, torch.Generator().manual_seed(0)
    centres = {"A": torch.zeros(dim), "B": 4 * torch.ones(dim)}
    nodes = []
    for i in range(200):
        rows = [centres["A"] + 0.5 * torch.randn(10, dim, generator=g)]
        if i % 20 == 0:
            rows.append(centres["B"] + 0.5 * torch.randn(1, dim, generator=g))
        x = torch.cat(rows)
        nodes.append(Node(x, torch.ones(len(x)), id=i, t=float(i)))
    kept, reach = {}, {}
    for keep in ("uniform", "coverage"):
        trainer = Trainer(dim, LearningConfig(min_valid_nodes=0, batch_nodes=8, memory_keep=keep,
                                              **{**NEAREST, "memory_size": 100}))
        for step in range(700):  # nodes become valid over time, then all are drawn
            trainer.step(nodes[: 10 + step // 3], t=float(step))
        assert trainer.memory.offered_count == 2010 and int(trainer.model.memory_count) == 100
        memory = trainer.model.memory
        kept[keep] = int(((memory - centres["B"]).norm(dim=1) < (memory - centres["A"]).norm(dim=1)).sum())
        walked_b = torch.cat([n.embeddings[10:] for n in nodes])
        reach[keep] = torch.cdist(walked_b, memory).min(dim=1).values.max().item()
        if keep == "coverage":  # the nearest-slot bookkeeping equals the brute-force one after ~1900 offers
            distances = torch.cdist(memory, memory)
            distances.fill_diagonal_(float("inf"))
            nearest, slot = distances.min(dim=1)
            assert torch.allclose(trainer.memory.nearest, nearest, atol=1e-4)
            assert torch.equal(trainer.memory.nearest_slot, slot)
            # each remembered row is still stamped with its own node's time
            owner = [min(range(len(nodes)), key=lambda i: (nodes[i].embeddings - row).abs().sum(1).min().item())
                     for row in memory[:20]]
            assert trainer.memory.times[:20].tolist() == [float(nodes[i].t) for i in owner]
    # uniform: B holds about its share of the memory (100 / 201 of its 10 walked segments) and a
    # walked B segment may lie far from every memory; coverage keeps most of them, all within A's spacing
    assert kept["coverage"] > 2 * kept["uniform"] and kept["coverage"] >= 6
    assert reach["coverage"] < 0.5 * reach["uniform"]


def rare_terrain_nodes(n: int = 80, dim: int = 8, seed: int = 0) -> tuple[list[Node], dict]:
    """Walked terrain A in every node; terrain B walked in 1 node of 10 and seen unwalked in all; never-walked C."""
    g = torch.Generator().manual_seed(seed)
    centres = {k: 3 * torch.eye(dim)[i] for i, k in enumerate("ABC")}

    def sample(k, m):
        return centres[k] + 0.3 * torch.randn(m, dim, generator=g)

    nodes = []
    for i in range(n):
        walked_b = 4 if i % 10 == 0 else 0
        x = torch.cat([sample("A", 10), sample("B", 12), sample("C", 6)])
        labels = torch.zeros(28)
        labels[:10] = 0.95
        labels[10:10 + walked_b] = 0.95
        nodes.append(Node(x, labels, id=i, t=0.5 * i))
    return nodes, {k: sample(k, 300) for k in "ABC"}


def test_nearest_novelty_keeps_a_rarely_walked_terrain_traversable_where_reconstruction_loses_it():
    nodes, probes = rare_terrain_nodes()
    paper = Trainer(8, LearningConfig(seed=0))
    fixed = Trainer(8, LearningConfig(seed=0, confidence_window=20, confidence_quantile=0.9,
                                      **{**NEAREST, "memory_size": 1024}))
    for trainer in (paper, fixed):
        train(trainer, nodes, 400)

    def medians(trainer):
        scores = {k: trainer.model.score(x) for k, x in probes.items()}
        return ({k: trav.median().item() for k, (trav, _) in scores.items()},
                {k: conf.median().item() for k, (_, conf) in scores.items()}, trainer.model.threshold.item())

    # B is walked in one node of ten but seen unwalked in all: the auto-encoder reconstructs it
    # worse than A, calls it unfamiliar, and its unwalked segments pull the terrain below the threshold
    trav, conf, threshold = medians(paper)
    assert trav["B"] < threshold and conf["B"] < 0.1
    # near a remembered walked segment, B is familiar: traversable, as A; C, never walked, is not
    trav, conf, threshold = medians(fixed)
    assert trav["A"] > 0.9 and trav["B"] > threshold > trav["C"]
    assert conf["B"] > 0.9 and conf["A"] > 0.9 and fixed.model.score(probes["C"])[1].max().item() < 0.01


def rarely_walked_familiar_terrain(**settings) -> tuple[dict[str, float], Trainer]:
    """A walked in every node; B walked in one node of 20 and seen unwalked in all; D, near B, and C never walked.

    The held-out medians of each terrain's score (and the threshold) after 800 steps with `settings`."""
    g = torch.Generator().manual_seed(0)
    centres = {k: 3 * torch.eye(8)[i] for i, k in enumerate("ABC")}
    centres["D"] = centres["B"] + 1.2 * torch.eye(8)[5]

    def sample(k, m):
        return centres[k] + 0.3 * torch.randn(m, 8, generator=g)

    nodes = []
    for i in range(200):
        x = torch.cat([sample("A", 10), sample("B", 12), sample("D", 12), sample("C", 6)])
        labels = torch.zeros(len(x))
        labels[:10] = 0.95
        if i % 20 == 0:
            labels[10:14] = 0.95
        nodes.append(Node(x, labels, id=i, t=0.5 * i))
    probes = {k: sample(k, 300) for k in "ABCD"}
    trainer = Trainer(8, LearningConfig(seed=0, confidence_window=20, confidence_quantile=0.9,
                                        memory_keep="coverage", **{**NEAREST, "memory_size": 256, **settings}))
    for step in range(800):  # nodes become valid over time
        trainer.step(nodes[: 10 + step // 4], t=0.1 * step)
    count = int(trainer.model.memory_count)
    assert count == 256 and torch.equal(trainer.memory.taus[:count], torch.full((count,), 0.95))  # as walked
    scores = {k: trainer.model.score(x) for k, x in probes.items()}
    assert scores["B"][1].median() > 0.95  # B is familiar whatever the loss: its walked segments are remembered
    return {**{k: trav.median().item() for k, (trav, _) in scores.items()},
            "threshold": trainer.model.threshold.item()}, trainer


def test_memory_replay_trains_a_rarely_walked_familiar_terrain_as_traversable():
    medians = {replay: rarely_walked_familiar_terrain(memory_replay=replay)[0] for replay in (0, 128)}
    # without replay, B's few walked segments lose against its many unwalked ones, each weighted by a small
    # 1 - c; replayed from the memory, they count in every batch
    before, after = medians[0], medians[128]
    assert before["B"] < 0.4 and after["B"] > 0.6 > after["threshold"]
    assert after["A"] > 0.9 and after["C"] < 0.05 and after["D"] < 0.05  # what was never walked stays low


def test_propagate_pulls_a_rarely_walked_familiar_terrain_up_with_its_walked_memories_tau():
    paper, _ = rarely_walked_familiar_terrain(memory_replay=0)
    pulled, _ = rarely_walked_familiar_terrain(memory_replay=0, untraversed="propagate")
    # B's unwalked segments, familiar, are pulled towards the 0.95 of the memories they lie nearest to
    assert paper["B"] < 0.4 and pulled["B"] > 0.6 > pulled["threshold"]
    assert pulled["A"] > 0.9 and pulled["C"] < 0.05  # unfamiliar ground is still pushed down
    # the cost: D, never walked but near B's look, is partly familiar and lifted with it (meadow's bushes beside
    # its grass, docs/learning.md), though still far below B
    assert paper["D"] < 0.05 and 0.1 < pulled["D"] < pulled["B"] - 0.5


def test_weight_decay_forgets_a_push_the_batches_no_longer_give():
    # A walked in every node; C seen unwalked in the first 40 nodes only, then 1000 steps on nodes without it
    g = torch.Generator().manual_seed(0)
    centre_a, centre_c = 3 * torch.eye(8)[0], 3 * torch.eye(8)[2]

    def nodes(with_c: bool, start: int) -> list[Node]:
        out = []
        for i in range(start, start + 40):
            x = torch.cat([centre_a + 0.3 * torch.randn(10, 8, generator=g)]
                          + ([centre_c + 0.3 * torch.randn(10, 8, generator=g)] if with_c else []))
            labels = torch.zeros(len(x))
            labels[:10] = 0.95
            out.append(Node(x, labels, id=i, t=0.5 * i))
        return out

    first, later = nodes(True, 0), nodes(False, 40)
    probe_a, probe_c = (c + 0.3 * torch.randn(300, 8, generator=g) for c in (centre_a, centre_c))
    scores = {}
    for decay in (0.0, 2.0):
        trainer = Trainer(8, LearningConfig(seed=0, weight_decay=decay, min_valid_nodes=0))
        assert isinstance(trainer.optimizer, torch.optim.AdamW if decay else torch.optim.Adam)  # 0: the paper's Adam
        train(trainer, first, 300)
        pushed = trainer.model.score(probe_c)[0].median().item()
        for step in range(1000):
            trainer.step(later, t=30 + 0.1 * step)
        scores[decay] = pushed, trainer.model.score(probe_c)[0].median().item(), trainer.model.score(probe_a)[0].median().item()
    (pushed, plain, walked), (_, decayed, walked_decayed) = scores[0.0], scores[2.0]
    assert pushed < 0.05 and plain < 0.1  # Adam keeps C where the push left it
    assert decayed > 0.5  # with the weights shrinking, C goes the way of what is still trained, the walked A
    assert walked > 0.9 and walked_decayed > 0.9
    with pytest.raises(ValueError, match="would shrink the weights by 60% a step"):
        LearningConfig(lr=0.01, weight_decay=60)


def test_confidence_quantile_and_window_fit_the_pooled_novelty():
    model = TraversabilityModel(4)
    values = torch.arange(1.0, 101.0)
    model.fit_confidence(values, quantile=0.9)
    assert model.conf_mu.item() == pytest.approx(torch.quantile(values, 0.9).item())
    assert model.conf_sigma.item() == pytest.approx(values.std(correction=0).item())
    trainer = Trainer(16, LearningConfig(min_valid_nodes=0, confidence_window=3))
    for seed in range(5):
        trainer.step(random_nodes(4, seed=seed))
    assert len(trainer.novelty_window) == 3
    assert trainer.model.conf_mu.item() == pytest.approx(torch.cat(tuple(trainer.novelty_window)).mean().item())


def test_a_model_without_nearest_novelty_keeps_the_state_and_description_older_model_files_have():
    paper = Trainer(16, LearningConfig()).model
    assert set(paper.state_dict()) == {"trunk.0.weight", "trunk.0.bias", "trunk.2.weight", "trunk.2.bias",
                                       "trav_head.weight", "trav_head.bias", "reco_head.weight", "reco_head.bias",
                                       "conf_mu", "conf_sigma", "threshold"}
    assert paper.describe() == {"dim": 16, "hidden": [256, 32], "confidence": "gaussian", "k_sigma": 2.0}
    nearest = Trainer(16, LearningConfig(**NEAREST)).model
    assert {"memory", "memory_count"} <= set(nearest.state_dict())
    assert nearest.describe()["memory_size"] == 64


@pytest.mark.parametrize("keep, replay, untraversed, centred", [
    ("uniform", 0, "weighted", False), ("coverage", 0, "weighted", False), ("coverage", 16, "weighted", False),
    ("coverage", 16, "propagate", False), ("coverage", 16, "propagate", True)])
def test_resume_with_nearest_novelty_equals_training_straight_through(keep, replay, untraversed, centred):
    nodes, _ = rare_terrain_nodes(40)  # 40 nodes x 10-14 walked segments into 64 slots: full after a few steps
    extra = dict(novelty_centre="image", scale_by_confidence=True) if centred else {}
    config = LearningConfig(seed=1, confidence_window=5, confidence_quantile=0.9, memory_keep=keep,
                            memory_replay=replay, untraversed=untraversed, **NEAREST, **extra)
    straight = Trainer(8, config)
    expected = train(straight, nodes, 60)
    first = Trainer(8, config)
    train(first, nodes, 30)
    again = resumed(first, 8, config)
    assert [(r.threshold, r.conf_mu) for r in train(again, nodes, 30)] == [
        (r.threshold, r.conf_mu) for r in expected[30:]]
    assert_same_state(again, straight)
    assert again.memory.offered_count == straight.memory.offered_count


def lit_scene_nodes(n: int = 60, dim: int = 8, seed: int = 0) -> tuple[list[Node], dict]:
    """Walked terrain A and never-walked C in every image; probes: one image of both, in the drive's light
    and in another light that moves every feature of the image alike (a cloud's shadow)."""
    g = torch.Generator().manual_seed(seed)
    centres = {k: 3 * torch.eye(dim)[i] for i, k in enumerate("AC")}

    def image():
        return torch.cat([centres["A"] + 0.3 * torch.randn(10, dim, generator=g),
                          centres["C"] + 0.3 * torch.randn(6, dim, generator=g)])

    labels = torch.cat([torch.full((10,), 0.95), torch.zeros(6)])
    nodes = [Node(image(), labels.clone(), id=i, t=0.5 * i) for i in range(n)]
    light = 2.0 * torch.ones(dim) / dim**0.5  # 2 feature units along the diagonal: farther than A's spread
    return nodes, {"drive": image(), "other light": image() + light}


@pytest.mark.parametrize("centre", ["none", "image"])
def test_centred_novelty_finds_walked_ground_familiar_in_another_light_and_the_never_walked_not(centre):
    nodes, probes = lit_scene_nodes()
    trainer = Trainer(8, LearningConfig(seed=0, confidence_window=20, confidence_quantile=0.9,
                                        novelty_centre=centre, **{**NEAREST, "memory_size": 1024}))
    train(trainer, nodes, 200)
    conf = {k: trainer.model.score(x)[1] for k, x in probes.items()}  # each probe one image
    assert conf["drive"][:10].min() > 0.9 and conf["drive"][10:].max() < 0.01
    if centre == "image":  # the light moved A and C alike, so each less the image's mean is where it was
        assert conf["other light"][:10].min() > 0.9 and conf["other light"][10:].max() < 0.01
    else:  # compared as they are, the walked ground in the other light is unfamiliar
        assert conf["other light"][:10].max() < 0.1


def test_centred_memory_replays_the_walked_segments_as_they_were_not_centred():
    nodes, _ = lit_scene_nodes(30)
    trainer = Trainer(8, LearningConfig(seed=0, novelty_centre="image", memory_replay=16, **NEAREST))
    train(trainer, nodes, 40)
    walked = torch.cat([n.embeddings[n.labels > 0] for n in nodes])
    rows, taus = trainer.memory.sample(50)
    exact = dict(compute_mode="donot_use_mm_for_euclid_dist")  # the matrix-product form errs by ~1e-3
    assert torch.cdist(rows, walked, **exact).amin(dim=1).max() < 1e-5  # each one a walked segment itself
    held = trainer.model.memory[: int(trainer.model.memory_count)]
    centred_walked = torch.cat([(n.embeddings - n.embeddings.mean(0))[n.labels > 0] for n in nodes])
    assert torch.cdist(held, centred_walked, **exact).amin(dim=1).max() < 1e-5  # what novelty compares: centred
    assert torch.all(taus == 0.95)


def test_scale_by_confidence_publishes_traversability_times_confidence_and_cuts_that():
    nodes, probes = rare_terrain_nodes()
    config = LearningConfig(seed=0, confidence_window=20, confidence_quantile=0.9, scale_by_confidence=True,
                            untraversed="propagate", threshold_rule="otsu", threshold_window=20,
                            **{**NEAREST, "memory_size": 1024})
    trainer = Trainer(8, config)
    train(trainer, nodes, 300)
    model = trainer.model
    for x in probes.values():
        published, conf = model.score(x)
        assert torch.equal(published, model(x)[0] * conf)
    # the never-walked C is published at its confidence or less, below the cut; the walked A above it
    assert model.score(probes["C"])[0].max().item() < 0.01 < model.threshold.item() < model.score(probes["A"])[0].median().item()
    scores = np.concatenate([s for s, _ in trainer.roc_window])  # the cut is of the published scores
    assert scores.max() <= 1.0 and model.threshold.item() == pytest.approx(otsu_threshold(scores)[0])


def test_novelty_centre_needs_nearest_novelty_and_says_how_to_set_it():
    with pytest.raises(ValueError, match="novelty_centre 'image' needs novelty 'nearest'"):
        LearningConfig(novelty_centre="image")
