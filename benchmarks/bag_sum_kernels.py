"""Perspective aggregation's sample-and-sum per decoder layer at tiny's full shapes: GroupedBagSum on the
native OpenVINO kernel, OpenVINO's EmbeddingBagPackedSum conversion and ONNX Runtime's fallback (the op's
ONNX function body), against BilinearBagSum's GridSample body on ONNX Runtime (what ONNX Runtime runs).

    python -m sparc.benchmarks.bag_sum_kernels --threads 2 --repeats 30

Shapes: 556 queries (300 learned + 256 memory), 8 groups, 208 samples (13 points x 2 views x 2 levels x
4 corners), C 256, 5,280 table rows (6 cameras, 256x704 at strides 16 and 32). ZERO_FRACTION of the
samples weigh zero in every group (a view the point is not seen in, a corner off the map), about as many
as the decoder's own inputs on a stored frame have (54-56% of the weights per layer); the native kernel
is also timed with no zero weights, to show what skipping them gives. BilinearBagSum: the same layer as
one node per level, 26 (point, view) samples each, placed as the decoder's are (`bilinear_feeds`), on
ONNX Runtime (its GridSample body) and on OpenVINO (the native BilinearBagSum kernel, and the corner
body into EmbeddingBagPackedSum that runs without the library).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable

import numpy as np

QUERIES, GROUPS, SAMPLES, CHANNELS = 556, 8, 208, 256
CAMS, LEVELS = 6, ((16, 44), (8, 22))  # cameras; (H, W) of the levels at strides 16 and 32
ROWS = CAMS * sum(h * w for h, w in LEVELS)  # feature-table rows
VIEW_SAMPLES = 26  # BilinearBagSum's samples per query and level: 13 points x 2 views
SPREAD = (0.03, 0.07)  # std of a query's samples in u, v (the reference decoder's on a stored frame)
ZERO_FRACTION = 0.55  # of the (query, group, sample) weights, as measured on a stored frame


def bag_sum_model():
    """One sparc::GroupedBagSum node with its function body, at the shapes above."""
    from sparc.export.op_models import grouped_bag_sum_model

    return grouped_bag_sum_model(ROWS, CHANNELS, QUERIES, GROUPS, SAMPLES)


def feeds(zero_fraction: float, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    weights = rng.random((QUERIES, GROUPS, SAMPLES)).astype(np.float32)
    dead = rng.random((QUERIES, 1, SAMPLES)) < zero_fraction  # (Q, 1, S): a sample weighs 0 in every group
    weights[np.broadcast_to(dead, weights.shape)] = 0.0
    return {
        "table": rng.normal(size=(ROWS, CHANNELS)).astype(np.float32),
        "idx": rng.integers(0, ROWS, (QUERIES, SAMPLES)),
        "weights": weights,
    }


def openvino_runner(model, threads: int, native: bool) -> Callable:
    import openvino

    from sparc.runtime.engine.backends.openvino_graph import add_sparc_ops, compile_config

    core = openvino.Core()
    ran = add_sparc_ops(core, native)
    if native and not ran.startswith("native"):
        raise SystemExit(f"the native kernels are not available: {ran}")
    compiled = core.compile_model(
        core.read_model(model.SerializeToString()), "CPU", compile_config("fp32", threads)
    )
    request = compiled.create_infer_request()
    return lambda f: request.infer(f)


def ort_runner(model, threads: int) -> Callable:
    import onnxruntime

    so = onnxruntime.SessionOptions()
    so.intra_op_num_threads = threads
    session = onnxruntime.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    return lambda f: session.run(None, f)


def bilinear_runner(threads: int, backend: Callable | None = None) -> Callable:
    """Both levels' BilinearBagSum nodes one after the other (one layer's sampling), on ONNX Runtime or
    on `backend(model, threads)`."""
    from sparc.export.op_models import bilinear_bag_sum_model

    backend = backend or ort_runner
    runs, first = [], 0
    for h, w in LEVELS:
        model = bilinear_bag_sum_model(CAMS, h, w, CHANNELS, QUERIES, GROUPS, VIEW_SAMPLES, offset=first)
        first += CAMS * h * w
        runs.append((backend(model, threads), first))
    return lambda f: [run({**f, "table": f["table"][:rows]}) for run, rows in runs]


def openvino_bilinear_runner(threads: int, native: bool) -> Callable:
    """Both levels' BilinearBagSum on OpenVINO as the runtime reads them (`read_graph`): the native
    BilinearBagSum kernel, or (no library) the corner body into EmbeddingBagPackedSum."""
    import onnx
    import openvino

    from sparc.runtime.engine.backends.openvino_graph import compile_config, read_graph

    def backend(model, threads):
        with tempfile.TemporaryDirectory() as tmp:
            onnx.save(model, f"{tmp}/b.onnx")
            core = openvino.Core()
            compiled = core.compile_model(
                read_graph(core, f"{tmp}/b.onnx", native), "CPU", compile_config("fp32", threads)
            )
        request = compiled.create_infer_request()
        return lambda f: request.infer(f)

    return bilinear_runner(threads, backend)


def bilinear_feeds(seed: int = 0) -> dict[str, np.ndarray]:
    """Samples placed as the decoder's are on a stored frame: each query's around one point of one view
    (per-query spread SPREAD of the image), the second view of a point seen in one (about half the
    samples) outside the image, where the decoder puts them."""
    rng = np.random.default_rng(seed)
    centre = rng.uniform(0.05, 0.95, (QUERIES, 1, 2))  # (Q, 1, 2)
    uv = centre + rng.normal(size=(QUERIES, VIEW_SAMPLES, 2)) * np.array(SPREAD)  # (Q, S, 2)
    uv[:, 1::2] = -1.0  # (Q, S, 2): the second view of each point not visible
    return {
        "table": rng.normal(size=(ROWS, CHANNELS)).astype(np.float32),
        "uv": uv.astype(np.float32),
        "view": np.repeat(rng.integers(0, CAMS, (QUERIES, 1)), VIEW_SAMPLES, axis=1),
        "weights": rng.random((QUERIES, GROUPS, VIEW_SAMPLES)).astype(np.float32),
    }


def median_ms(run: Callable, f: dict, repeats: int, clock: Callable[[], float] = time.perf_counter) -> float:
    """Median ms of `run(f)` by `clock`: wall time, or this process's CPU time (time.process_time: all
    its threads' CPU seconds, which other processes on a shared machine barely change)."""
    run(f)  # warm-up
    times = []
    for _ in range(repeats):
        start = clock()
        run(f)
        times.append((clock() - start) * 1e3)
    return statistics.median(times)


def measure(threads: int, repeats: int, cpu_time: bool = False) -> dict[str, float]:
    """Median ms per layer of each implementation (wall, or CPU time summed over threads)."""
    model, typical, dense = bag_sum_model(), feeds(ZERO_FRACTION), feeds(0.0)
    clock = time.process_time if cpu_time else time.perf_counter
    native = openvino_runner(model, threads, native=True)
    return {
        f"native kernel ({ZERO_FRACTION:.0%} zero weights)": median_ms(native, typical, repeats, clock),
        "native kernel (no zero weights)": median_ms(native, dense, repeats, clock),
        "OpenVINO EmbeddingBagPackedSum": median_ms(
            openvino_runner(model, threads, False), typical, repeats, clock
        ),
        "ONNX Runtime fallback (function body)": median_ms(
            ort_runner(model, threads), typical, repeats, clock
        ),
        "ONNX Runtime BilinearBagSum (GridSample body)": median_ms(
            bilinear_runner(threads), bilinear_feeds(), repeats, clock
        ),
        "OpenVINO BilinearBagSum (native kernel)": median_ms(
            openvino_bilinear_runner(threads, True), bilinear_feeds(), repeats, clock
        ),
        "OpenVINO BilinearBagSum (corners, EmbeddingBagPackedSum)": median_ms(
            openvino_bilinear_runner(threads, False), bilinear_feeds(), repeats, clock
        ),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--cpu-time", action="store_true", help="CPU ms (all threads) instead of wall ms")
    args = parser.parse_args(argv)
    unit = "CPU ms" if args.cpu_time else "ms"
    for name, ms in measure(args.threads, args.repeats, args.cpu_time).items():
        print(f"{name:45s} {ms:8.2f} {unit} per layer")


if __name__ == "__main__":
    main()
