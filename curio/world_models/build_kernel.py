"""Builds the native LSTM kernel into its cache: ``python -m curio.world_models.build_kernel``.

Compiles ``_lstm_kernel.c`` with ``-Wall -Wextra -Werror`` (and ``-O3
-march=native``, or ``-O3`` where the compiler refuses that) unless an intact
build of the same source, flags, compiler version and CPU is cached; a stale or
corrupt one is replaced. Prints where the library is and which backends this
machine now has. Exits with status 1 (and the compiler's output) when the
build fails; ``--optional`` makes that a warning with status 0, for installers
that must not fail without a compiler.

Examples:
    python -m curio.world_models.build_kernel
    python -m curio.world_models.build_kernel --force --cflags=-O3
    python -m curio.world_models.build_kernel --optional
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Parses ``argv``, builds, prints the result; returns the exit status."""
    from ._backends import available_backends
    from ._native import KernelBuildError, build_kernel

    parser = argparse.ArgumentParser(prog="python -m curio.world_models.build_kernel", description=__doc__.splitlines()[0])
    parser.add_argument("--force", action="store_true", help="rebuild even if the cached build is current")
    parser.add_argument("--cflags", default=None, help="optimisation flags instead of the default '-O3 -march=native'")
    parser.add_argument("--cache", default=None, help="cache folder (default $CURIO_KERNEL_CACHE or ~/.cache/curio/kernels)")
    parser.add_argument("--optional", action="store_true", help="a failed build is a warning, exit status 0")
    args = parser.parse_args(argv)
    try:
        path = build_kernel(args.cflags.split() if args.cflags is not None else None, force=args.force, cache=args.cache)
    except KernelBuildError as err:
        print(f"curio: the native kernel was not built: {err}", file=sys.stderr)
        print("curio: the world model runs on the 'torch' backend (slower on the CPU)", file=sys.stderr)
        return 0 if args.optional else 1
    print(f"curio: native kernel at {path}")
    if args.cache is None:
        for name, state in available_backends().items():
            print(f"  {name}: {state}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
