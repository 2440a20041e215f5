"""The local web page: on 127.0.0.1 with an ephemeral port, every request bounded by a timeout."""

import http.client
import json
import re
import threading
import urllib.error
import urllib.request
import uuid

import pytest

from recon.core.contracts.geometry import VIEW_NAMES
from recon.core.data import layout
from recon.core.reconstruct.export import OUTPUT_FILES
from recon.core.reconstruct.pipeline import ReconstructionPipeline
from recon.core.reconstruct.serve import MAX_BODY_BYTES, make_server

from support import make_checkpoint, make_dataset, png_claiming

TIMEOUT = 60


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    root = make_dataset(tmp_path_factory.mktemp("serve-data"), count=1)
    folder = root / layout.SAMPLES / "000000"
    return {v: (folder / f"{v}.png").read_bytes() for v in VIEW_NAMES}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    ckpt = make_checkpoint(tmp_path_factory.mktemp("serve-ckpt") / "fixed.pt")
    srv = make_server(
        ReconstructionPipeline.from_checkpoint(ckpt), "127.0.0.1", 0, tmp_path_factory.mktemp("serve-out")
    )
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()
    thread.join(TIMEOUT)


def multipart(files: list[tuple[str, str, bytes]]) -> tuple[bytes, str]:
    """A form of ``(field, file name, bytes)`` parts, in order (so a field may repeat)."""
    boundary = uuid.uuid4().hex
    body = b""
    for field, name, data in files:
        body += (
            (
                f'--{boundary}\r\nContent-Disposition: form-data; name="{field}"; filename="{name}"\r\n'
                "Content-Type: application/octet-stream\r\n\r\n"
            ).encode()
            + data
            + b"\r\n"
        )
    return body + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


def post(server, files) -> tuple[int, dict]:
    body, content_type = multipart(files)
    request = urllib.request.Request(server.url + "reconstruct", data=body, headers={"Content-Type": content_type})
    try:
        with urllib.request.urlopen(request, timeout=TIMEOUT) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def get(server, path) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(server.url.rstrip("/") + path, timeout=TIMEOUT) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def named(views, **replace):
    files = {v: (f"{v}.png", data) for v, data in views.items()}
    files.update(replace)
    return [(field, name, data) for field, (name, data) in files.items()]


def test_the_page_is_served(server):
    status, page = get(server, "/")
    assert status == 200 and b"drop images here" in page and b'name="front"' in page


def test_five_images_give_a_reconstruction_to_view_and_download(server, views):
    status, result = post(server, named(views))
    assert status == 200, result
    assert result["views"] == list(VIEW_NAMES) and set(result["fusion_weights"]) == set(VIEW_NAMES)
    status, page = get(server, result["viewer"])
    assert status == 200 and b"plotly" in page.lower()
    for name in ("model.binvox", "model.obj", "voxels.npy"):
        status, data = get(server, result["files"][name])
        assert status == 200 and data == (server.out_dir / result["id"] / name).read_bytes()


@pytest.mark.parametrize(
    "replace, status, message",
    [
        ({"top": ("notes.txt", b"hello")}, 400, "'notes.txt' \\(view top\\) is not an image"),
        ({"top": ("top.png", b"")}, 400, "'top.png' \\(view top\\) is empty"),
        ({"bottom": ("bottom.png", b"x")}, 400, "unknown form field 'bottom'"),
        (
            {"top": ("big.png", png_claiming(5000, 5000))},
            400,
            "'big.png' \\(view top\\) is 5000x5000 = 25,000,000 pixels, over",
        ),
    ],
)
def test_bad_uploads_are_refused_naming_the_file(server, views, replace, status, message):
    code, result = post(server, named(views, **replace))
    assert code == status and re.search(message, result["error"]), result


def test_a_missing_view_is_refused_for_a_fixed_view_fuser(server, views):
    code, result = post(server, [(v, f"{v}.png", views[v]) for v in ("front", "left")])
    assert code == 400 and "missing view(s) right, back, top" in result["error"]


def test_a_duplicate_view_is_refused(server, views):
    code, result = post(server, named(views) + [("front", "again.png", views["front"])])
    assert code == 400 and "duplicate view name 'front': 'front.png' and 'again.png'" in result["error"]


def test_an_oversized_upload_is_refused_before_it_is_read(server):
    host, port = server.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=TIMEOUT)
    conn.putrequest("POST", "/reconstruct")
    conn.putheader("Content-Type", "multipart/form-data; boundary=x")
    conn.putheader("Content-Length", str(MAX_BODY_BYTES + 1))
    conn.endheaders()  # and never send the body: the server must answer without waiting for it
    response = conn.getresponse()
    assert response.status == 413 and "over the limit" in json.loads(response.read())["error"]
    conn.close()


@pytest.mark.parametrize(
    "path",
    [
        "/r/../../etc/passwd",
        "/r/%2e%2e/%2e%2e/etc/passwd",
        "/etc/passwd",
        "/r/" + "0" * 32 + "/model.binvox",
        "/r/" + "0" * 32 + "/../fixed.pt",
    ],
)
def test_nothing_outside_the_results_is_served(server, path):
    assert get(server, path)[0] == 404


def test_everything_written_stays_in_the_output_folder_under_fixed_names(server, views):
    post(server, named(views, front=("../../escape.png", views["front"])))
    for path in server.out_dir.rglob("*"):
        rel = path.relative_to(server.out_dir).parts
        assert re.fullmatch("[0-9a-f]{32}", rel[0])
        assert len(rel) == 1 or (len(rel) == 2 and rel[1] in OUTPUT_FILES)
    assert not list(server.out_dir.parent.rglob("escape.png"))
