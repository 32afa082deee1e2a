"""heap.keep_freed_memory: glibc keeps the matcher's large buffers for the next scan."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def _run(code: str, **env) -> str:
    return subprocess.run([sys.executable, "-c", code], env={**os.environ, **env}, check=True,
                          capture_output=True, text=True).stdout.strip()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")
def test_freed_buffers_stay_mapped_and_the_switch_turns_it_off():
    # A 16 MB buffer allocated and freed: with the setting the heap keeps it (resident memory does
    # not fall back); without it glibc unmaps it at once.
    code = """
import numpy as np
from radar_lidar_loc.heap import keep_freed_memory
def rss(): return int(open('/proc/self/statm').read().split()[1]) * 4096 / 2**20
ok = keep_freed_memory()
a = np.ones(4 * 1024 * 1024, np.float32); before = rss(); del a
print(ok, keep_freed_memory(), round(before - rss()))
"""
    ok, again, dropped = _run(code).split()
    assert ok == "True" and again == "True" and int(dropped) < 2
    ok, _, dropped = _run(code, RLL_KEEP_HEAP="0").split()
    assert ok == "False" and int(dropped) >= 14
