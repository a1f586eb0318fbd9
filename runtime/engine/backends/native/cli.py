"""`sparc-build-kernels`: builds (or finds) the native OpenVINO kernels for this machine."""

from __future__ import annotations

import argparse

from sparc.runtime.engine.backends.native.build import build, cache_root


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="sparc-build-kernels",
        description="Build the sparc OpenVINO extension library (C++) for this machine into "
        f"{cache_root()} (needs cmake and a C++ compiler; without it the graphs run their fallbacks).",
    )
    parser.add_argument(
        "--force", action="store_true", help="rebuild even when a library or failed log is cached"
    )
    args = parser.parse_args(argv)
    status = build(force=args.force, verbose=True)
    print(status.describe())
    return 0 if status.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
