"""Benchmarks: ``python -m dpm4d_torch.bench NAME [options]``.

Each benchmark lives in :mod:`dpm4d_torch.benchmarks` as a module with a ``main(argv)``
that prints medians over repeats. ``all`` runs every one that exists.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys

import dpm4d_torch.benchmarks as _benchmarks
from dpm4d_torch.allocator import retain_freed_memory


def available() -> list[str]:
    """Names of the benchmark modules."""
    return sorted(m.name for m in pkgutil.iter_modules(_benchmarks.__path__) if not m.name.startswith("_"))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    names = available()
    if not argv or argv[0] in ("-h", "--help"):
        print(f"usage: python -m dpm4d_torch.bench {{{'|'.join(names + ['all'])}}} [options]")
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    retain_freed_memory()  # as the entry points that run the pipeline (dpm4d_torch.allocator)
    if name == "all":
        for n in names:
            print(f"== {n}")
            importlib.import_module(f"dpm4d_torch.benchmarks.{n}").main(rest)
        return 0
    if name not in names:
        print(f"unknown benchmark {name!r}; available: {', '.join(names)}", file=sys.stderr)
        return 2
    return int(importlib.import_module(f"dpm4d_torch.benchmarks.{name}").main(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
