"""The validation's tolerances and error measures.

Per precision and output kind (geometry, scores, features) a `Tolerance`; the detection-level gate
(DETECTION_TOLERANCE, FP32_DETECTION_TOLERANCE on the same inputs) with the band of a top-k list's cut
(`cut_band`) and the agreement a top-k group's rows need (ROW_AGREEMENT). `metrics` gives the
max abs diff, max rel diff and cosine of a tensor, `judged_error` its error over the allowed error.
The relative difference is taken only where the reference is not near zero (|ref| > NEAR_ZERO *
max|ref| of the tensor); elsewhere a ratio to a near-zero value says nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# An element is "near zero" when |ref| <= NEAR_ZERO * max|ref| of its tensor: no relative error there.
NEAR_ZERO = 1e-3


@dataclass(frozen=True)
class Tolerance:
    atol: float
    rtol: float = 0.0  # times max |reference| of the tensor
    min_cosine: float | None = None

    def limit(self, ref_scale: float) -> float:
        return self.atol + self.rtol * ref_scale

    def describe(self) -> str:
        s = f"{self.atol:g}" + (f"+{self.rtol:g}*max|ref|" if self.rtol else "")
        return s + (f", cos>={self.min_cosine:g}" if self.min_cosine else "")


# Geometry-valued outputs (metres, m/s, s): absolute tolerances; features: relative to their scale.
_METRIC = {"boxes", "new_mem_ref", "new_mem_vel", "new_mem_age", "new_mem_pose"}
_SCORES = {"scores"}
# "fp32": one graph on the torch model's inputs of that graph (tight: about 1e-4 on boxes and scores).
#   Features: 1e-4 plus 1e-4 of the tensor's largest value (deep random-init ResNet-50 features reach
#   ~100, where FP32 conv rounding alone gives ~1e-3).
# "fp32-chain": the three graphs chained over frames, each backend on its own features and memory; the
#   decoder amplifies upstream differences (4e-4 m on full-size tiny boxes), so the chain is printed
#   against 10x looser tolerances and judged at detection level (DETECTION_TOLERANCE).
TOLERANCES = {
    "fp32": {"metric": Tolerance(1e-4), "scores": Tolerance(1e-4), "feature": Tolerance(1e-4, 1e-4)},
    "fp32-chain": {"metric": Tolerance(1e-3), "scores": Tolerance(1e-4), "feature": Tolerance(1e-3, 1e-4)},
    "fp16": {
        "metric": Tolerance(0.05, 2e-3),
        "scores": Tolerance(1e-2),
        "feature": Tolerance(0.0, 2e-2, min_cosine=0.999),
    },
    # INT8 (static QDQ, sparc.export.int8): features by cosine >= 0.97 (0.976 on the full-size tiny
    # backbone); the detection-level gate decides.
    "int8": {
        "metric": Tolerance(0.05, 2e-3),
        "scores": Tolerance(2e-2),
        "feature": Tolerance(0.0, 0.25, min_cosine=0.97),
    },
}
# Detection-level gate of a chain: matched fraction, 95th percentile centre distance, 99th percentile
# score delta. Percentiles, not maxima: the largest score delta comes from one query that took another
# memory slot, not from rounding (trained tiny, FP16 chain: max 0.043, p99 0.014); the max is reported.
DETECTION_TOLERANCE = {"matched": 0.9, "centre_m_p95": 0.2, "score_p99": 0.02}
# The same gate for FP32 on the torch model's inputs of the decoder (tight). Six decoder layers at a
# large image size move box centres by FP32 rounding alone past the 1e-4 m row tolerance (large: 4% of
# rows at 1e-4..1e-3 m); a discrete choice inside the decoder (kNN neighbours, best view, per-column
# top-k) at a near tie may tip the other way and move one query by millimetres to centimetres. Such
# queries stay matched (same label, nearby centre) and land in the percentiles' tail (large: centre
# p95 5e-5 m, score delta p99 3e-6).
FP32_DETECTION_TOLERANCE = {"matched": 0.99, "centre_m_p95": 1e-3, "score_p99": 1e-4}
# The boxes users see: of the reference's boxes scoring above min_score, the fraction a same-class box
# of the other run matches with its centre within radius_m. The INT8 chain's detection-level verdict
# (the INT8 pass chooses by it) and, over the accuracy frames, part of the accuracy gate.
BOX_MATCH = {"matched": 0.95, "min_score": 0.3, "radius_m": 0.5}
DETECTION_TOLERANCES = {"fp32": FP32_DETECTION_TOLERANCE, "int8": BOX_MATCH}  # else DETECTION_TOLERANCE
MATCH_RADIUS_M = 2.0  # a torch detection matches a same-label detection of the other run this close
# Fraction of a top-k group's rows that must agree within tolerance after matching. FP16/INT8: entries
# near the k-th score may change places with the first ones left out. FP32: a discrete choice (kNN
# neighbours, best view, top-k) at a near tie may tip the other way (5 of 300 rows on base); exact ties
# go the same way in both (sparc.ops.topk).
ROW_AGREEMENT = {"fp32": 0.98, "fp32-chain": 0.98, "fp16": 0.9, "int8": 0.9}
# The pushed memory (a top-k list of queries, memory_len rows) is judged through the detections it leads
# to in the chain over consecutive frames, in every precision; directly only when it is not finite. One
# near-tie swap at the cut changes 1 of memory_len rows, more than 2% of a short memory.
MEMORY_OUTPUTS = {"new_mem_embed", "new_mem_ref", "new_mem_vel", "new_mem_age", "new_mem_pose"}


def detection_tolerance(judge: str) -> dict[str, float]:
    """The detection-level gate of a tolerance set (DETECTION_TOLERANCES, else DETECTION_TOLERANCE)."""
    return DETECTION_TOLERANCES.get(judge, DETECTION_TOLERANCE)


def cut_band(judge: str) -> float:
    """Score distance to the k-th (lowest kept) score within which a row of a top-k list is "near the
    cut": such rows may trade places with the first ones left out, so they are compared as a set.
    The judge's score tolerance: a score that may move this far may cross the cut."""
    return TOLERANCES[judge]["scores"].atol


def tolerance_for(precision: str, output: str) -> Tolerance:
    kind = "metric" if output in _METRIC else "scores" if output in _SCORES else "feature"
    return TOLERANCES[precision][kind]


def metrics(ref: np.ndarray, test: np.ndarray) -> tuple[float, float, float]:
    """(max abs diff, max rel diff, cosine similarity) in float64.

    The relative diff |test - ref| / |ref| is taken over the elements whose reference is not near zero,
    |ref| > NEAR_ZERO * max|ref| (1e-3 of the tensor's scale), and is 0 when there are none: next to a
    reference of 1e-7 in a tensor reaching 10, a rounding difference of 1e-5 is a ratio of 100 that
    says nothing about the graph (the absolute diff and the cosine judge those elements).
    """
    r, t = ref.astype(np.float64).ravel(), test.astype(np.float64).ravel()
    if r.size == 0:
        return 0.0, 0.0, 1.0
    d = np.abs(r - t)
    mag = np.abs(r)
    big = mag > NEAR_ZERO * mag.max()
    rel = float((d[big] / mag[big]).max()) if big.any() else 0.0
    nr, nt = np.linalg.norm(r), np.linalg.norm(t)
    cos = 1.0 if nr == 0 and nt == 0 else float(r @ t / max(nr * nt, 1e-30))
    return float(d.max()), rel, cos


def judged_error(ref: np.ndarray, test: np.ndarray, tol: Tolerance) -> tuple[float, str]:
    """(error / allowed error, description) of a float tensor: max abs diff against the tolerance's
    limit, and (when the cosine is below the tolerance's min_cosine) 1 - cosine against 1 - min_cosine.
    <= 1: within tolerance. The FP16 pass ranks its candidate graphs by the same number."""
    if not np.isfinite(test).all():
        return 1e9, "non-finite values"
    max_abs, _, cos = metrics(ref, test)
    limit = tol.limit(float(np.abs(ref).max()) if ref.size else 0.0)
    score, what = max_abs / max(limit, 1e-30), f"max abs {max_abs:.3g} (limit {limit:.3g})"
    if tol.min_cosine is not None and cos < tol.min_cosine:
        cos_score = (1.0 - cos) / max(1.0 - tol.min_cosine, 1e-12)
        if cos_score > score:
            score, what = cos_score, f"cosine {cos:.6f} (min {tol.min_cosine:g})"
    return score, what
