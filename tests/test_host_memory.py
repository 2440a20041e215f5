"""The host allocator's settings: large freed blocks are kept for reuse, and given back on demand.

Each check runs in a fresh interpreter, since the settings hold for the rest of a process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from recon.core.run.host_memory import OPT_OUT, _glibc

pytestmark = pytest.mark.skipif(_glibc() is None or not hasattr(_glibc(), "mallinfo2"),
                                reason="needs glibc 2.33+ (mallopt, malloc_trim, mallinfo2)")

# Reports, in MiB, what five rounds of making and freeing a 64 MiB tensor leave: the most in
# mmapped blocks (hblkhd) while one is in use, what is free in the heap (fordblks) after the
# last, and the resident set before and after ``release``, with ``keep`` and ``release`` as asked.
_PROBE = """
import ctypes, json, sys, torch
from recon.core.run.host_memory import _glibc, keep_freed_memory, release_freed_memory
class Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost".split()]
libc = _glibc(); libc.mallinfo2.restype = Info
mib = lambda field: getattr(libc.mallinfo2(), field) / 2**20
rss = lambda: next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS:")) / 1024
kept = keep_freed_memory() if "keep" in sys.argv else None
mapped = []
for _ in range(5):
    x = torch.ones(16 * 2**20)
    mapped.append(mib("hblkhd"))
    del x
free, resident = mib("fordblks"), rss()
if "release" in sys.argv:
    release_freed_memory()
print(json.dumps({"kept": kept, "mapped_in_use": max(mapped), "free_after": free, "released": resident - rss()}))
"""


def _probe(*args: str, env: dict | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != OPT_OUT} | (env or {})
    done = subprocess.run([sys.executable, "-c", _PROBE, *args], capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


def test_by_default_a_large_tensor_is_its_own_mapping():
    # What the settings change: without them each tensor is mmapped, and unmapped when freed.
    out = _probe()
    assert out["mapped_in_use"] >= 64 and out["free_after"] < 64


def test_kept_memory_stays_in_the_heap_until_released():
    out = _probe("keep")
    assert out["kept"] is True
    assert out["mapped_in_use"] < 64  # from the heap
    assert out["free_after"] >= 64  # kept, not unmapped
    assert out["released"] < 16  # nothing given back unasked
    assert _probe("keep", "release")["released"] >= 60


def test_the_opt_out_leaves_the_defaults():
    out = _probe("keep", env={OPT_OUT: "0"})
    assert out["kept"] is False and out["mapped_in_use"] >= 64 and out["free_after"] < 64


def test_the_recon_command_keeps_freed_memory(monkeypatch):
    from recon.core import cli

    calls = []
    monkeypatch.setattr(cli, "keep_freed_memory", lambda: calls.append(True))
    assert cli.main(["plugins"]) == 0
    assert calls == [True]
