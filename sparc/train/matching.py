"""Hungarian matching of queries to ground truth, per decoder layer (DETR3D / StreamPETR).

cost[q, g] = cls_weight * focal_cost(logit[q, label_g]) + box_weight * sum_d w_d |pred[q, d] - gt[g, d]|
with focal_cost(x) = alpha (1 - p)^gamma (-log p) - (1 - alpha) p^gamma (-log(1 - p)), p = sigmoid(x):
the focal loss of calling q positive for g's class minus that of calling it negative. Entries with an
unknown (NaN) target, e.g. velocity of a one-annotation instance, add nothing. Only valid queries (not
empty memory slots) take part. scipy's linear_sum_assignment gives the minimum-cost assignment.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

FOCAL_EPS = 1e-12


def focal_cost(
    logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> torch.Tensor:
    """[Q, G] classification cost of logits [Q, K] for ground-truth labels [G]."""
    p = torch.sigmoid(logits.float())
    neg = -(1 - p + FOCAL_EPS).log() * (1 - alpha) * p.pow(gamma)
    pos = -(p + FOCAL_EPS).log() * alpha * (1 - p).pow(gamma)
    return (pos - neg)[:, labels]


def l1_cost(pred: torch.Tensor, target: torch.Tensor, code_weights: torch.Tensor) -> torch.Tensor:
    """[Q, G] weighted L1 distance between codes pred [Q, 10] and target [G, 10] (NaN targets skipped)."""
    diff = (pred.float()[:, None, :] - target.float()[None, :, :]).abs()  # (Q, G, 10)
    diff = torch.where(torch.isnan(diff), torch.zeros_like(diff), diff)
    return (diff * code_weights.to(diff)).sum(-1)


def match_cost(
    logits, codes, labels, targets, code_weights, cls_weight=2.0, box_weight=0.25, alpha=0.25, gamma=2.0
) -> torch.Tensor:
    """[Q, G] total matching cost."""
    return cls_weight * focal_cost(logits, labels, alpha, gamma) + box_weight * l1_cost(
        codes, targets, code_weights
    )


@torch.no_grad()
def hungarian_match(
    logits: torch.Tensor,
    codes: torch.Tensor,
    valid: torch.Tensor,
    labels: torch.Tensor,
    targets: torch.Tensor,
    code_weights: torch.Tensor,
    **cost_kw,
) -> tuple[np.ndarray, np.ndarray]:
    """(query indices, ground-truth indices) of the minimum-cost matching, min(valid queries, G) pairs,
    sorted by ground-truth index. logits [Q, K], codes [Q, 10], valid [Q] bool, labels [G], targets [G, 10]."""
    g = labels.shape[0]
    rows = torch.nonzero(valid, as_tuple=False)[:, 0]
    if g == 0 or rows.numel() == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    cost = match_cost(logits[rows], codes[rows], labels, targets, code_weights, **cost_kw)
    cost = torch.nan_to_num(cost, nan=1e8, posinf=1e8, neginf=-1e8).double().cpu().numpy()
    q, t = linear_sum_assignment(cost)
    order = np.argsort(t, kind="stable")
    return rows.cpu().numpy()[q[order]].astype(np.int64), t[order].astype(np.int64)
