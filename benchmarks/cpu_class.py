"""The CPU class of a machine, from its /proc/cpuinfo flags: which matrix kernels it has natively.

Targets and committed results are stated per class, not per machine (the machines change, the classes
recur). A CPU gets the first class whose flags it has:

- `amx`: AMX tiles for bf16 or int8: native bf16 and int8 matrix products;
- `avx512-bf16-vnni`, `avx512-bf16`, `avx512-vnni`, `avx512`: AVX-512F, with AVX512-BF16 (native bf16 dot
  products) and AVX512-VNNI (native int8 dot products) where the CPU has them;
- `avx2-vnni`, `avx2`: AVX2, with AVX-VNNI (256-bit int8 dot products) where present; bf16 is emulated;
- `baseline`: none of these (another ISA, or an older x86).

The results folder of a run is `<class>-<cores>core` (`results_folder`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from sparc.runtime.engine.backends.base import NATIVE_BF16_FLAGS

AMX_FLAGS = frozenset({"amx_bf16", "amx_int8"})
# The precisions beyond fp32 that have native matrix kernels, and the flags that give them.
NATIVE_FLAGS = {
    "bf16": NATIVE_BF16_FLAGS,
    "int8": frozenset({"amx_int8", "avx512_vnni", "avx_vnni"}),
}


@dataclass(frozen=True)
class CpuClass:
    """What a CPU's flags say about its matrix kernels."""

    name: str  # e.g. "amx", "avx512-bf16-vnni", "avx2"
    native: tuple[str, ...]  # precisions beyond fp32 with native kernels ("bf16", "int8")

    def has_native(self, precision: str) -> bool:
        """fp32 always; bf16 / int8 only where the CPU has their dot-product instructions."""
        return precision == "fp32" or precision in self.native

    def to_dict(self) -> dict:
        return {"class": self.name, "native": list(self.native)}


def _name(flags: frozenset[str]) -> str:
    if flags & AMX_FLAGS:
        return "amx"
    if "avx512f" in flags:
        extras = [tag for flag, tag in (("avx512_bf16", "bf16"), ("avx512_vnni", "vnni")) if flag in flags]
        return "-".join(["avx512", *extras])
    if "avx2" in flags:
        return "avx2-vnni" if "avx_vnni" in flags else "avx2"
    return "baseline"


def classify(flags: Iterable[str]) -> CpuClass:
    """The class of a CPU with these /proc/cpuinfo flags."""
    have = frozenset(flags)
    native = tuple(p for p, needs in NATIVE_FLAGS.items() if have & needs)
    return CpuClass(_name(have), native)


def results_folder(cpu: CpuClass, cores: int) -> str:
    """The results folder name of a run on `cores` cores of a CPU of class `cpu`, e.g. "avx2-2core"."""
    return f"{cpu.name}-{cores}core"
