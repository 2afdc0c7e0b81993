"""dpm4d_torch.allocator: freed per-frame buffers stay mapped (no page faults on reuse)."""

import os
import subprocess
import sys
import textwrap

import pytest

from dpm4d_torch.allocator import retain_freed_memory

_CHILD = textwrap.dedent(
    """
    import ctypes, resource, sys, torch
    from dpm4d_torch.allocator import retain_freed_memory
    # a known starting point: glibc's dynamic thresholds depend on the process's history,
    # so first map every block above 64 KiB (each frame's buffers then fault in afresh)
    ctypes.CDLL("libc.so.6").mallopt(-3, 65536)
    on = retain_freed_memory() if sys.argv[1] == "1" else False
    def faults():
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    def frame():  # a frame's buffers (sizes of the 10-part model's maps), written and freed
        bufs = [torch.empty(n).fill_(1.0) for n in (2_300_000, 5_500_000, 900_000, 3_600_000)]
        return float(sum(b[0] for b in bufs))
    for _ in range(5):  # the heap settles
        frame()
    f0 = faults()
    for _ in range(10):
        frame()
    print(int(on), (faults() - f0) / 10)
    """
)


def _child(flag: str, env: dict | None = None) -> tuple[int, float]:
    e = dict(os.environ, **(env or {}))
    out = subprocess.run([sys.executable, "-c", _CHILD, flag], capture_output=True, text=True, env=e, check=True)
    on, per_frame = out.stdout.split()
    return int(on), float(per_frame)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc settings: Linux only")
def test_freed_buffers_are_reused_without_page_faults():
    on, with_setting = _child("1")
    if not on:
        pytest.skip("the C library is not glibc: retain_freed_memory does nothing here")
    _, without = _child("0")
    pages = 4 * 12_300_000 / 4096
    assert without > 0.9 * pages  # mapped and unmapped every frame: every page faults again
    assert with_setting < 0.05 * pages


def test_switched_off_by_the_environment():
    on, _ = _child("1", {"DPM4D_RETAIN_MEMORY": "0"})
    assert on == 0


@pytest.mark.parametrize("kw", [{"mmap_threshold": 0}, {"trim_threshold": -5}, {"mmap_threshold": 1.5},
                                {"trim_threshold": True}])
def test_bad_thresholds_name_the_argument(kw):
    name = next(iter(kw))
    with pytest.raises(ValueError, match=name):
        retain_freed_memory(**kw)
