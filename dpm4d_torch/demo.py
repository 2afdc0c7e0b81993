"""``python -m dpm4d_torch.demo``: the main job on the embedded default data.

Runs every stage of the pipeline that exists, in order, and writes its outputs under
``outputs/demo``.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("dpm4d_torch demo: no pipeline stages are available yet")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
