"""Cosine k-means over feature cells, for `stego_knn` (its docstring says how and why).

Apart from the plugin class so that listing plugins (`wvn plugins`) imports no torch.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def kmeans_pp(points: torch.Tensor, k: int, generator: torch.Generator) -> torch.Tensor:
    """k-means++ seeding on unit vectors with cosine distance: k x E centres."""
    P = points.shape[0]
    first = torch.randint(P, (1,), generator=generator, device=points.device)
    centres = [points[first[0]]]
    distance = (1 - points @ centres[0]).clamp_min(0)
    for _ in range(k - 1):
        weights = distance**2
        if float(weights.sum()) == 0:  # every cell already coincides with a centre
            weights = torch.ones_like(weights)
        pick = torch.multinomial(weights, 1, generator=generator)[0]
        centres.append(points[pick])
        distance = torch.minimum(distance, (1 - points @ points[pick]).clamp_min(0))
    return torch.stack(centres)


def fill_empty(assign: torch.Tensor, similarity: torch.Tensor, k: int) -> torch.Tensor:
    """Give every empty cluster the worst-fitting cell of a cluster with more than one."""
    counts = torch.bincount(assign, minlength=k)
    empty = torch.nonzero(counts == 0).flatten().tolist()
    if not empty:
        return assign
    assign = assign.clone()
    fit = similarity.gather(1, assign[:, None]).squeeze(1)
    candidates = iter(torch.argsort(fit).tolist())  # worst fit first
    for cluster in empty:
        cell = next(c for c in candidates if counts[assign[c]] > 1)
        counts[assign[cell]] -= 1
        assign[cell] = cluster
        counts[cluster] = 1
    return assign


def kmeans_cosine(points: torch.Tensor, k: int, iterations: int, generator: torch.Generator, *,
                  start: torch.Tensor | None = None, centres: str = "spherical", tolerance: float | None = None):
    """Cluster P x E vectors by cosine similarity: (k x E unit centres, P cluster ids with every id used).

    `start`: the first centres (k-means++ on the unit vectors when None). `centres`:
    'spherical' (normalised mean of the unit vectors) or 'mean' (mean of the vectors as
    given). It stops when no assignment changes, when the summed shift of the centres,
    squared, is below `tolerance`, or after `iterations`.
    """
    unit = F.normalize(points, dim=1)
    mean = centres == "mean"
    if start is None:
        current = kmeans_pp(unit, k, generator)
    else:
        current = start.to(points) if mean else F.normalize(start.to(points), dim=1)
    assign = None
    for _ in range(iterations):
        similarity = unit @ (F.normalize(current, dim=1) if mean else current).T
        new = fill_empty(similarity.argmax(1), similarity, k)
        if assign is not None and torch.equal(new, assign):
            break
        assign = new
        summed = torch.zeros_like(current).index_add_(0, assign, points if mean else unit)
        previous = current
        current = summed / torch.bincount(assign, minlength=k)[:, None] if mean else F.normalize(summed, dim=1)
        if tolerance is not None and float((current - previous).norm(dim=1).sum()) ** 2 < tolerance:
            break
    return (F.normalize(current, dim=1) if mean else current), assign
