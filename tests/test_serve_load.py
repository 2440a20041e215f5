"""A bounded load test of `recon serve` on the loopback address: a few dozen requests, many-part
bodies, bodies near and over the size limit, uploads at once; the server is the real command
in a process of its own, whose peak memory and CPU time are read from /proc."""

from __future__ import annotations

import http.client
import json
import os
import subprocess
import sys
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

from recon.core.contracts.geometry import VIEW_NAMES
from recon.core.reconstruct.serve import MAX_BODY_BYTES, MAX_FILE_BYTES

from support import make_checkpoint

pytestmark = pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads the server's /proc entry")

TIMEOUT = 60
# The bounds this test holds the server to, with room for a busy machine; measured on the project's
# shared 2-core machine: 0.018 s, 0.67 s, 153 MB and 1 MB.
MANY_PARTS_CPU_S = 0.25  # per request of 8 MB of empty parts (147,000 parts: 40 s before the parts were bounded)
LARGE_CPU_S = 2.0  # per upload of five images of about 9.4 MB each, decoded, reconstructed and written
PEAK_OVER_BASELINE_MB = 400  # the server's peak resident memory over its size after warming up
# What stays once the uploads are done: 1 MB on most runs, 119 MB once on a clean CI-like run (after
# the uploads at once: the threads' malloc arenas); an upload kept would leave 47 MB each, 12 of them.
LEFT_OVER_BASELINE_MB = 250


def _status(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) // 1024  # kB to MB
    raise KeyError(key)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def _form(parts: list[tuple[str, str, bytes]]) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    chunks = []
    for field, name, data in parts:
        chunks.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{field}"; filename="{name}"\r\n'
                      "Content-Type: application/octet-stream\r\n\r\n".encode() + data + b"\r\n")
    return b"".join(chunks) + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


def _post(port: int, body: bytes, content_type: str) -> tuple[int, dict]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=TIMEOUT)
    try:
        conn.request("POST", "/reconstruct", body=body, headers={"Content-Type": content_type})
        response = conn.getresponse()
        return response.status, json.loads(response.read())
    finally:
        conn.close()


def _get(port: int, path: str = "/") -> int:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=TIMEOUT)
    try:
        conn.request("GET", path)
        response = conn.getresponse()
        response.read()
        return response.status
    finally:
        conn.close()


def _png(side: int, seed: int) -> bytes:
    noise = np.random.default_rng(seed).integers(0, 256, (side, side, 3), dtype=np.uint8)
    return cv2.imencode(".png", noise, [cv2.IMWRITE_PNG_COMPRESSION, 0])[1].tobytes()  # stored: its size is its pixels


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    ckpt = make_checkpoint(tmp_path_factory.mktemp("load-ckpt") / "fixed.pt")
    out = tmp_path_factory.mktemp("load-out")
    proc = subprocess.Popen(
        [sys.executable, "-m", "recon.core.cli", "serve", "--checkpoint", str(ckpt), "--port", "0", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    try:
        line = proc.stdout.readline()  # recon serve: http://127.0.0.1:PORT/ (...)
        assert line.startswith("recon serve: http://127.0.0.1:"), line + proc.stderr.read()
        yield proc.pid, int(line.split(":")[3].split("/")[0])
    finally:
        proc.terminate()
        proc.wait(TIMEOUT)


def test_the_server_stays_within_its_bounds_under_load_and_keeps_answering(server):
    pid, port = server
    small = _form([(v, f"{v}.png", _png(32, i)) for i, v in enumerate(VIEW_NAMES)])
    for _ in range(3):  # warm up: the model's first runs, the page's first writes
        assert _post(port, *small)[0] == 200
    baseline = _status(pid, "VmRSS")
    figures = {"baseline_mb": baseline}

    many = _form([("front", "", b"")] * 147_000)  # 8 MB of empty parts
    assert 7_000_000 < len(many[0]) <= MAX_BODY_BYTES
    cpu = _cpu_s(pid)
    for _ in range(10):
        status, result = _post(port, *many)
        assert status == 413 and "parts, over the limit" in result["error"]
    figures["many_parts_cpu_s"] = (_cpu_s(pid) - cpu) / 10

    side = int((MAX_FILE_BYTES * 0.9 / 3) ** 0.5)  # about 9.4 MB a file, 47 MB a body
    large = _form([(v, f"{v}.png", _png(side, i)) for i, v in enumerate(VIEW_NAMES)])
    assert MAX_BODY_BYTES * 0.85 < len(large[0]) <= MAX_BODY_BYTES
    cpu = _cpu_s(pid)
    for _ in range(6):
        assert _post(port, *large)[0] == 200
    figures["large_cpu_s"] = (_cpu_s(pid) - cpu) / 6

    with ThreadPoolExecutor(6) as pool:  # more at once than the server takes
        statuses = [status for status, _ in pool.map(lambda _: _post(port, *large), range(6))]
    assert set(statuses) <= {200, 429} and statuses.count(200) >= 1, statuses
    figures["at_once"] = statuses

    over = b"x" * (MAX_BODY_BYTES + 1024 * 1024)
    for _ in range(4):  # sent whole, and the client reads the answer
        status, result = _post(port, over, "multipart/form-data; boundary=x")
        assert status == 413 and "over the limit of" in result["error"]

    start = time.perf_counter()
    assert _get(port) == 200 and _post(port, *small)[0] == 200
    figures["answer_after_s"] = time.perf_counter() - start
    figures["peak_mb"] = _status(pid, "VmHWM")
    figures["left_mb"] = _status(pid, "VmRSS")
    print("load figures:", json.dumps(figures))  # shown with pytest -s
    assert figures["many_parts_cpu_s"] < MANY_PARTS_CPU_S, figures
    assert figures["large_cpu_s"] < LARGE_CPU_S, figures
    assert figures["peak_mb"] - baseline < PEAK_OVER_BASELINE_MB, figures
    assert figures["left_mb"] - baseline < LEFT_OVER_BASELINE_MB, figures
