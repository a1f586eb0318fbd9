"""A class's precision, confidence and TP-error curves at the 101 recall points, and AP / TP errors
from them: the nuScenes devkit's accumulate, calc_ap and calc_tp on matched predictions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TP_METRICS = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
RECALL_POINTS = 101


@dataclass
class ClassMatches:
    """One class's predictions at one threshold in descending score order, matched within their sample:
    the sample index (in gt.sample_tokens order), score and TP flag of each, the TP errors of the
    matched ones (in the same order), and the GT count of every sample."""

    sample: np.ndarray
    scores: np.ndarray
    tp: np.ndarray
    errs: dict[str, np.ndarray]
    npos: np.ndarray


def curves(m: ClassMatches | None, weights: np.ndarray | None = None) -> dict | None:
    """accumulate's curves from one class's matches; `weights` (per sample, integer) counts each
    sample that many times, as if its predictions and GT were repeated (a bootstrap resample)."""
    if m is None:
        return None
    tp, scores, errs, npos = m.tp, m.scores, m.errs, int(m.npos.sum())
    if weights is not None:
        rep = weights[m.sample]  # (predictions,): copies of each prediction
        tp_rep = rep[tp == 1]  # (matches,)
        tp, scores = np.repeat(tp, rep), np.repeat(scores, rep)
        errs = {k: np.repeat(v, tp_rep) for k, v in errs.items()}
        npos = int((m.npos * weights).sum())
    if npos == 0 or not tp.any():
        return None
    ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
    rec_pts = np.linspace(0, 1, RECALL_POINTS)
    prec = np.interp(rec_pts, ctp / npos, ctp / (ctp + cfp), right=0)
    conf = np.interp(rec_pts, ctp / npos, scores, right=0)
    mconf = scores[tp == 1][::-1]
    out = {"precision": prec, "confidence": conf}
    for k in TP_METRICS:
        out[k] = np.interp(conf[::-1], mconf, _cummean(errs[k])[::-1])[::-1]
    return out


def calc_ap(md: dict | None, min_recall: float, min_precision: float) -> float:
    if md is None:
        return 0.0
    prec = md["precision"][round(100 * min_recall) + 1 :] - min_precision
    return float(np.mean(np.clip(prec, 0, None))) / (1.0 - min_precision)


def calc_tp(md: dict | None, min_recall: float, metric: str) -> float:
    if md is None:
        return 1.0
    first = round(100 * min_recall) + 1
    nz = np.flatnonzero(md["confidence"])
    last = int(nz[-1]) if len(nz) else 0
    return 1.0 if last < first else float(np.mean(md[metric][first : last + 1]))


def _cummean(x: np.ndarray) -> np.ndarray:
    """Cumulative mean ignoring NaNs (0 where none is finite yet)."""
    s = np.nancumsum(x)
    n = np.cumsum(~np.isnan(x))
    return np.divide(s, n, out=np.zeros_like(s), where=n != 0)
