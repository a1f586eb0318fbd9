"""Every preset through the export ladder: `python -m sparc.benchmarks.presets`.

    python -m sparc.benchmarks.presets [--presets tiny small base large truckscenes]
        [--precisions fp32 fp16] [--int8 tiny ...] [--work DIR] [-o benchmarks/results]

Per preset, as a new user would: `sparc-init --variant V --seed S` (seeded random init, BatchNorm
calibrated), then `sparc-export CK -o OUT --precision fp32 fp16 [int8]`, each in its own process. Per
export: each requested rung's verdict (passed and published, or failed and why, from the export's
manifest and its console), the exit code, the wall time and the export process's peak RSS (its
`wait4` rusage: the same number /usr/bin/time reports). The table goes to
OUT/<cpu class>/presets.{json,md}; a preset already in the JSON is replaced, the others kept, so
presets may be measured in separate runs. The exports themselves are removed after reading (--keep:
kept under WORK).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from sparc.benchmarks import meta
from sparc.benchmarks.cpu_class import classify, results_folder
from sparc.benchmarks.errors import BenchError
from sparc.config import PRESETS
from sparc.runtime.engine.execution import cpu_cores
from sparc.spec import DEFAULT_PRECISIONS

RESULTS = Path(__file__).parent / "results"
SCHEMA = "sparc-presets/1"
PRESET_ORDER = ("tiny", "small", "base", "large", "truckscenes")
# sparc-export's last line about the rungs (sparc.export.summary.format_outcome)
_OUTCOME = re.compile(r"^(published: .*|nothing published .*)$", re.M)
_FAILED = re.compile(r"NOT published \(failed\): (.*)$|nothing published \(fp32 failed\): (.*)$", re.M)


def cpu_class() -> str:
    """This machine's results folder name, "<CPU class>-<cores>core" (benchmarks/cpu_class.py), e.g.
    avx2-2core."""
    return results_folder(classify(meta.cpu_info()["flags"]), cpu_cores())


def run_measured(cmd: list[str], log_path: Path, nice: int) -> tuple[int, float, float]:
    """(exit code, wall seconds, peak RSS MB) of `cmd` in its own process, stdout+stderr to log_path."""
    start = time.perf_counter()
    with open(log_path, "w", encoding="utf-8") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, preexec_fn=lambda: os.nice(nice))
        _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    kb = usage.ru_maxrss  # KB on Linux
    return proc.returncode, time.perf_counter() - start, kb / 1024


def checkpoint(preset: str, seed: int, work: Path, nice: int) -> Path:
    """The preset's seeded random-init checkpoint under `work` (sparc-init once)."""
    path = work / f"{preset}-seed{seed}.pt"
    if not path.is_file():
        cmd = [
            sys.executable,
            "-m",
            "sparc.cli_init",
            "--variant",
            preset,
            "--seed",
            str(seed),
            "-o",
            str(path),
        ]
        code, _, _ = run_measured(cmd, work / f"{preset}-init.log", nice)
        if code != 0:
            raise BenchError(
                f"sparc-init --variant {preset} exited {code}; see {work / f'{preset}-init.log'}"
            )
    return path


def rung_verdicts(out: Path, console: str, precisions: list[str]) -> dict[str, str]:
    """{precision: "pass" | "FAIL: why"} from the export's manifest (published ones and its
    failed_precisions) or, when nothing was published, its console's outcome line."""
    from sparc.runtime.engine.manifest import Manifest, ManifestError

    try:
        m = Manifest.load(out)
        failed, have = m.failed_precisions, set(m.precisions)
    except ManifestError:
        failed, have = _failed_from_console(console), set()
    verdicts = {}
    for p in precisions:
        if p in have:
            verdicts[p] = "pass"
        elif p in failed:
            verdicts[p] = f"FAIL: {failed[p]}"
        else:
            verdicts[p] = "not reached" if "fp32" in failed else "FAIL: no verdict (see the log)"
    return verdicts


def _failed_from_console(console: str) -> dict[str, str]:
    """{precision: why} from the outcome line's "fp16: why; int8: why" list."""
    m = next(_FAILED.finditer(console), None)
    text = (m.group(1) or m.group(2)) if m else ""
    out: dict[str, str] = {}
    for item in re.split(r"; (?=(?:fp32|fp16|int8): )", text):
        prec, sep, why = item.partition(": ")
        if sep:
            out[prec.strip()] = why.strip()
    return out


def export_preset(preset: str, precisions: list[str], ck: Path, work: Path, nice: int, keep: bool) -> dict:
    """One preset's row: sparc-export in its own process, its rung verdicts, time and peak RSS."""
    out = work / f"{preset}-export"
    log_path = work / f"{preset}-export.log"
    cmd = [sys.executable, "-m", "sparc.export.cli", str(ck), "-o", str(out), "--precision", *precisions]
    code, seconds, rss = run_measured([*cmd, "--force"], log_path, nice)
    console = log_path.read_text(encoding="utf-8", errors="replace")
    row = {
        "preset": preset,
        "precisions": precisions,
        "verdicts": rung_verdicts(out, console, precisions),
        "exit_code": code,
        "seconds": round(seconds, 1),
        "peak_rss_mb": round(rss),
        "outcome": next((m.group(1) for m in _OUTCOME.finditer(console)), ""),
        "command": " ".join(["sparc-export", ck.name, "-o", out.name, "--precision", *precisions]),
        "git": meta.git_commit(),  # each row may come from a separate run
    }
    if not keep:
        subprocess.run(["rm", "-rf", str(out), str(out.parent / f"{out.name}.failed")], check=False)
    return row


def write_table(rows: dict[str, dict], folder: Path, meta: dict) -> None:
    """folder/presets.json (rows by preset, meta) and folder/presets.md (one line per preset)."""
    folder.mkdir(parents=True, exist_ok=True)
    order = sorted(rows, key=lambda p: PRESET_ORDER.index(p) if p in PRESET_ORDER else len(PRESET_ORDER))
    doc = {"schema": SCHEMA, "meta": meta, "rows": [rows[p] for p in order]}
    (folder / "presets.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    rungs = [p for p in ("fp32", "fp16", "int8") if any(p in rows[r]["precisions"] for r in order)]
    lines = [
        f"# Every preset through the export ladder ({meta['cpu_class']})",
        "",
        meta["note"],
        "",
        "| preset | " + " | ".join(rungs) + " | exit | export s | peak RSS MB |",
        "|---|" + "---|" * len(rungs) + "---|---|---|",
    ]
    for p in order:
        r = rows[p]
        cells = [r["verdicts"].get(k, "-").replace("|", "/")[:160] for k in rungs]
        lines.append(
            f"| {p} | "
            + " | ".join(cells)
            + f" | {r['exit_code']} | {r['seconds']:.0f} | {r['peak_rss_mb']} |"
        )
    (folder / "presets.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sparc.benchmarks.presets", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--presets", nargs="+", choices=sorted(PRESETS), default=list(PRESET_ORDER))
    p.add_argument("--precisions", nargs="+", choices=("fp32", "fp16"), default=list(DEFAULT_PRECISIONS))
    p.add_argument("--int8", nargs="*", default=[], metavar="PRESET", help="presets exported with int8 too")
    p.add_argument("--seed", type=int, default=0, help="sparc-init seed")
    p.add_argument("--work", type=Path, default=Path("/tmp/sparc-presets"), help="checkpoints, exports, logs")
    p.add_argument(
        "-o", "--output", type=Path, default=RESULTS, help="results root (a CPU-class folder inside)"
    )
    p.add_argument("--nice", type=int, default=10, help="niceness of the child processes")
    p.add_argument("--keep", action="store_true", help="keep the exports under --work")
    p.add_argument(
        "--note",
        default="Measured on a shared, noisy machine (other jobs on the same cores): times and peak RSS "
        "are indicative.",
        help="the table's first line: how quiet the machine was",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    folder = args.output / cpu_class()
    old = folder / "presets.json"
    rows = {r["preset"]: r for r in json.loads(old.read_text())["rows"]} if old.is_file() else {}
    meta = {
        "cpu_class": cpu_class(),
        "seed": args.seed,
        "note": f"{args.note} Checkpoints: `sparc-init --variant V --seed {args.seed}` (random init, "
        "BatchNorm calibrated); exports on the generated validation recording (3 frames).",
    }
    for preset in args.presets:
        precisions = [*args.precisions, *(["int8"] if preset in args.int8 else [])]
        print(f"{preset}: sparc-init + sparc-export --precision {' '.join(precisions)} ...", flush=True)
        ck = checkpoint(preset, args.seed, args.work, args.nice)
        rows[preset] = export_preset(preset, precisions, ck, args.work, args.nice, args.keep)
        r = rows[preset]
        print(
            f"  exit {r['exit_code']}, {r['seconds']:.0f} s, peak RSS {r['peak_rss_mb']} MB: {r['verdicts']}",
            flush=True,
        )
        write_table(rows, folder, meta)
    print(f"wrote {folder / 'presets.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
