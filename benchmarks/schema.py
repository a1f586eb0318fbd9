"""The results JSON's schema (`SCHEMA_ID`) and its checker.

One document with "meta" (machine, CPU flags and class, versions, git commit, date, command, load),
"settings" (with "configurations": the planned list, timed or not), "peaks" (matrix multiply, and 3x3 Conv as "op", per engine
and precision), "bandwidth" (the triad), "exports", "rows" (one per timed configuration; every statistic
a number; its "validation" verdict, "ran_as" per graph, "limit" with each graph's floor and x floor,
"frame_floor", "compile" for torch.compile rows, and "accuracy": NDS/mAP/AMOTA or null), "failed"
(configurations not timed, with why: "skipped" ones were ruled out by the export's validation, a failed
torch.compile or emulated kernels), "accuracy" (the scorers and the recording, or null), "ratios",
"scaling" and "gpu". `check_schema(doc)` lists every missing or mistyped field. Version 2 added the CPU
class, the bandwidth, the floors and torch.compile; `READABLE` lists the versions the README table reads.

A schema is a dict of required keys ("*": every key of the doc), a one-element list (a list of such
items) or a type name; written out here rather than as JSON Schema so that the benchmark needs no
validator package.
"""

from __future__ import annotations

from numbers import Real

SCHEMA_ID = "sparc-bench/2"
READABLE = ("sparc-bench/1", SCHEMA_ID)  # results documents readme_table.py reads (committed runs)
NUM, STR, INT, LIST, DICT, BOOL = "number", "string", "integer", "list", "dict", "bool"
STATS = {k: NUM for k in ("mean", "p50", "p90", "p99", "max", "min", "noise_min", "noise_max")} | {
    "n": INT,
    "repeat_p50": [NUM],
}
LIMIT = {
    k: NUM
    for k in (
        "achieved_gflops",
        "achieved_gbytes_s",
        "peak_gflops",
        "fraction_of_peak",
        "compute_floor_ms",
        "memory_floor_ms",
        "floor_ms",
        "x_floor",
        "unfused_memory_ms",
    )
} | {"flops": INT, "bytes_moved": INT, "bytes_min": INT, "bound": STR}
FRAME_FLOOR = {k: NUM for k in ("graphs_floor_ms", "preprocess_ms", "floor_ms", "x_floor", "x_floor_wall")}
CHECK = {"max_abs": NUM, "cosine": NUM, "worst": STR}
COMPILE = {"seconds": NUM, "by_graph": {"*": NUM}, "check": {"*": CHECK}, "errors": {"*": STR}}
BANDWIDTH = {
    "gbytes_s": NUM,
    "array_mb": NUM,
    "cache_mb": NUM,
    "threads": INT,
    "repeats": INT,
    "by_repeat": [NUM],
    "method": STR,
}
ROW = {
    "variant": STR,
    "backend": STR,
    "precision": STR,
    "schedule": STR,
    "device": STR,
    "label": STR,
    "export_mode": STR,
    "describe": DICT,
    "setup_s": NUM,
    "peak_rss_mb": NUM,
    "frames_measured": INT,
    "frames_failed": INT,
    "repeats": INT,
    "peak_gflops": NUM,
    "pid": INT,
    "torch_loaded": BOOL,
    "repeat_windows": [[NUM]],
    "frame_issues": [STR],
    "load_average_1min": [NUM],
    "stages": {"*": STATS},
    "frame_latency": STATS,
    "frame_wall": STATS,
    "sum_of_stages": STATS,
    "concurrency_saved": STATS,
    "throughput_fps": {"mean": NUM, "noise_min": NUM, "noise_max": NUM},
    "limit": {"*": LIMIT},
    "frame_floor": FRAME_FLOOR,
    "validation": {"status": STR, "detail": STR, "agreement": STR},
    "ran_as": {"*": STR},
}
ROW_ACCURACY = {"results": STR, "frames": INT, "NDS": NUM, "mAP": NUM}
ACCURACY = {"recording": STR, "split": STR, "scorers": {"detection": STR}, "labelled": BOOL, "note": STR}
RATIO = {
    "name": STR,
    "variant": STR,
    "metric": STR,
    "numerator": STR,
    "denominator": STR,
    "value": NUM,
    "low": NUM,
    "high": NUM,
    "meaning": STR,
}
SCHEMA = {
    "schema": STR,
    "meta": {
        "command": STR,
        "date": STR,
        "python_executable": STR,
        "machine": {
            "platform": STR,
            "cores": INT,
            "cpu": {"model": STR, "key_flags": [STR], "flags": [STR], "class": STR, "native": [STR]},
            "ort_providers": [STR],
        },
        "versions": {"python": STR, "onnxruntime": STR, "numpy": STR},
        "git": {"commit": STR, "dirty_files": [STR]},
        "load_average_before": [NUM],
        "load_average_after": [NUM],
    },
    "settings": {
        "variants": [STR],
        "backends": [STR],
        "precisions": [STR],
        "schedules": [STR],
        "device": STR,
        "frames": INT,
        "warmup": INT,
        "repeats": INT,
        "full_matrix": BOOL,
        "export_mode": STR,
        "recording": STR,
        "configurations": [{"label": STR, "variant": STR, "backend": STR, "precision": STR, "schedule": STR}],
    },
    "peaks": [{"engine": STR, "precision": STR, "device": STR, "gflops": NUM, "n": INT}],
    "bandwidth": BANDWIDTH,
    "exports": {"*": {"export_dir": STR, "mode": STR, "precisions": [STR], "notes": [STR]}},
    "rows": [ROW],
    "failed": [{"label": STR, "error": STR}],
    "ratios": [RATIO],
    "gpu": {"device": STR, "cuda_available": BOOL, "note": STR},
}
SCALING = {
    "variant": STR,
    "rounds": INT,
    "note": STR,
    "axes": {
        "*": {
            "rows": [
                {
                    "size": INT,
                    "valid_points": INT,
                    "graphs": {"*": {**STATS, "flops": INT, "bytes_moved": INT}},
                }
            ],
            "exponents": {"*": {"latency": NUM, "flops": NUM, "bytes_moved": NUM, "latency_local": [NUM]}},
        }
    },
}


def _type_ok(value, kind: str) -> bool:
    if kind == NUM:
        return isinstance(value, Real) and not isinstance(value, bool)
    if kind == INT:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, {STR: str, LIST: list, DICT: dict, BOOL: bool}[kind])


def check_schema(doc, schema=None, path: str = "") -> list[str]:
    """Every field of `schema` missing from `doc` or of the wrong type, as "path: problem" strings.

    A dict schema lists required keys ("*" = every key of the doc); a one-element list schema means
    a list of such items; a string is a type name."""
    schema = SCHEMA if schema is None else schema
    if isinstance(schema, str):
        return (
            [] if _type_ok(doc, schema) else [f"{path or '/'}: expected {schema}, got {type(doc).__name__}"]
        )
    if isinstance(schema, list):
        if not isinstance(doc, list):
            return [f"{path}: expected a list, got {type(doc).__name__}"]
        return [p for i, item in enumerate(doc) for p in check_schema(item, schema[0], f"{path}[{i}]")]
    if not isinstance(doc, dict):
        return [f"{path}: expected an object, got {type(doc).__name__}"]
    problems = []
    for key, sub in schema.items():
        if key == "*":
            problems += [p for k, v in doc.items() for p in check_schema(v, sub, f"{path}/{k}")]
        elif key not in doc:
            problems.append(f"{path}/{key}: missing")
        else:
            problems += check_schema(doc[key], sub, f"{path}/{key}")
    if path == "" and schema is SCHEMA:
        problems += _optional_parts(doc)
    return problems


def _optional_parts(doc: dict) -> list[str]:
    """The parts that may be null or absent: scaling, the accuracy section, each row's accuracy and a
    torch.compile row's "compile"."""
    problems = []
    if doc.get("scaling") is not None:
        problems += check_schema(doc["scaling"], SCALING, "/scaling")
    if doc.get("accuracy") is not None:
        problems += check_schema(doc["accuracy"], ACCURACY, "/accuracy")
    for i, r in enumerate(doc.get("rows", [])):
        acc = r.get("accuracy") if isinstance(r, dict) else None
        if acc is not None and "error" not in acc:
            problems += check_schema(acc, ROW_ACCURACY, f"/rows[{i}]/accuracy")
        if isinstance(r, dict) and "compile" in r:
            problems += check_schema(r["compile"], COMPILE, f"/rows[{i}]/compile")
    return problems
