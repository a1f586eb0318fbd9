"""Detection losses on every decoder layer (StreamPETR / DETR3D):

per layer: cls_weight * sigmoid focal loss over every valid query x class (one-hot targets for the
matched queries, zeros elsewhere) + box_weight * weighted L1 between matched predictions and their
targets' codes (velocity included; NaN target entries masked), both summed and divided by the number
of matched boxes (at least 1). The total is the sum over layers (auxiliary losses on every layer).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from sparc.train.matching import hungarian_match


def sigmoid_focal_loss(
    logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> torch.Tensor:
    """Element-wise focal loss [..] of logits and {0, 1} targets (the sum is taken by the caller)."""
    logits, targets = logits.float(), targets.float()
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return alpha_t * (1 - p_t).pow(gamma) * ce


def focal_term(logits, valid, query_idx, labels, num_norm: float, alpha=0.25, gamma=2.0) -> torch.Tensor:
    """Focal loss of one layer: logits [Q, K], valid [Q], matched query_idx [M] with labels [M]."""
    target = torch.zeros_like(logits, dtype=torch.float32)
    if len(query_idx):
        target[query_idx, labels] = 1.0
    loss = sigmoid_focal_loss(logits, target, alpha, gamma) * valid[:, None].float()
    return loss.sum() / num_norm


def l1_term(codes, query_idx, target_codes, code_weights, num_norm: float) -> torch.Tensor:
    """Weighted L1 of one layer: codes [Q, 10]; matched query_idx [M] and target_codes [M, 10]."""
    if len(query_idx) == 0:
        return codes.sum() * 0.0
    pred = codes[query_idx].float()
    known = ~torch.isnan(target_codes)
    diff = (pred - torch.nan_to_num(target_codes.float())).abs() * known
    return (diff * code_weights.to(diff)).sum() / num_norm


def detection_losses(
    logits: torch.Tensor,
    codes: torch.Tensor,
    valid: torch.Tensor,
    labels: torch.Tensor,
    targets: torch.Tensor,
    tc,
) -> tuple[torch.Tensor, dict[str, torch.Tensor], list]:
    """(total loss, {"l{i}.cls" / "l{i}.box": term}, per-layer matches) over all layers.

    logits [L, Q, K], codes [L, Q, 10], valid [Q], labels [G], targets [G, 10]; tc: a TrainConfig."""
    weights = torch.tensor(tc.code_weights, dtype=torch.float32, device=codes.device)
    terms, matches = {}, []
    for i in range(logits.shape[0]):
        q, g = hungarian_match(
            logits[i].detach(),
            codes[i].detach(),
            valid,
            labels,
            targets,
            weights,
            cls_weight=tc.match_cls_weight,
            box_weight=tc.match_box_weight,
            alpha=tc.focal_alpha,
            gamma=tc.focal_gamma,
        )
        num_norm = float(max(len(q), 1))
        qi, gi = torch.from_numpy(q).to(codes.device), torch.from_numpy(g).to(codes.device)
        matches.append((q, g))
        terms[f"l{i}.cls"] = tc.cls_weight * focal_term(
            logits[i], valid, qi, labels[gi], num_norm, tc.focal_alpha, tc.focal_gamma
        )
        terms[f"l{i}.box"] = tc.box_weight * l1_term(codes[i], qi, targets[gi], weights, num_norm)
    return sum(terms.values()), terms, matches


def denoising_losses(dn_logits: torch.Tensor, dn_codes: torch.Tensor, dn, tc) -> dict[str, torch.Tensor]:
    """{"l{i}.dn_cls" / "l{i}.dn_box": term} of the denoising queries on every layer, without matching:
    query j's target is its own box (dn: sparc.train.denoising.DenoisingQueries). Focal loss over all D
    queries (negatives' targets all zero), L1 over the positives, both divided by the positives (>= 1).

    dn_logits [L, D, K], dn_codes [L, D, 10]."""
    weights = torch.tensor(tc.code_weights, dtype=torch.float32, device=dn_codes.device)
    pos = torch.nonzero(dn.positive).flatten()  # (P,)
    num_norm = float(max(len(pos), 1))
    every = torch.ones(dn_logits.shape[1], dtype=torch.bool, device=dn_logits.device)  # (D,)
    terms = {}
    for i in range(dn_logits.shape[0]):
        cls = focal_term(dn_logits[i], every, pos, dn.labels[pos], num_norm, tc.focal_alpha, tc.focal_gamma)
        box = l1_term(dn_codes[i], pos, dn.codes[pos], weights, num_norm)
        terms[f"l{i}.dn_cls"] = tc.dn_weight * tc.cls_weight * cls
        terms[f"l{i}.dn_box"] = tc.dn_weight * tc.box_weight * box
    return terms
