"""The local web page: on 127.0.0.1 with an ephemeral port, every request bounded by a timeout."""

import contextlib
import http.client
import json
import re
import socket
import tempfile
import threading
import time
import urllib.error
import urllib.request

import pytest

from recon.core.cli import main
from recon.core.contracts.geometry import VIEW_NAMES
from recon.core.data import layout
from recon.core.reconstruct import serve
from recon.core.reconstruct.export import OUTPUT_FILES
from recon.core.reconstruct.pipeline import ReconstructionPipeline
from recon.core.reconstruct.serve import MARKER, MAX_BODY_BYTES, MAX_PARTS, MAX_THREADS, MAX_UPLOADS, make_server

from support import TIMEOUT, make_checkpoint, make_dataset, multipart, png_claiming, post


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    root = make_dataset(tmp_path_factory.mktemp("serve-data"), count=1)
    folder = root / layout.SAMPLES / "000000"
    return {v: (folder / f"{v}.png").read_bytes() for v in VIEW_NAMES}


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return make_checkpoint(tmp_path_factory.mktemp("serve-ckpt") / "fixed.pt")


@pytest.fixture(scope="module")
def pipeline(ckpt):
    return ReconstructionPipeline.from_checkpoint(ckpt)


@contextlib.contextmanager
def serving(pipeline, out_dir, log=None):
    srv = make_server(pipeline, "127.0.0.1", 0, out_dir, log=log)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    try:
        yield srv
    finally:
        srv.shutdown()
        srv.server_close()
        thread.join(TIMEOUT)


@pytest.fixture(scope="module")
def log():
    return []


@pytest.fixture(scope="module")
def server(pipeline, tmp_path_factory, log):
    with serving(pipeline, tmp_path_factory.mktemp("serve-out"), log.append) as srv:
        yield srv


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
        assert len(rel) == 1 or (len(rel) == 2 and rel[1] in OUTPUT_FILES | {MARKER})
    assert not list(server.out_dir.parent.rglob("escape.png"))


# The page and the log ---------------------------------------------------------------------------


def test_the_page_links_every_output_shows_thumbnails_and_says_which_file_became_which_view(server, views):
    status, page = get(server, "/")
    assert all(f'id="thumb-{v}"'.encode() in page for v in VIEW_NAMES)
    assert b"URL.createObjectURL" in page and b"Object.entries(data.files)" in page
    status, result = post(server, named(views, front=("my front.png", views["front"])))
    assert status == 200, result
    assert set(result["files"]) == OUTPUT_FILES  # every format: npy, binvox, obj, ply, stl, the page, the JSON
    assert result["inputs"] == {**{v: f"{v}.png" for v in VIEW_NAMES}, "front": "my front.png"}
    for url in result["files"].values():
        assert get(server, url)[0] == 200


def test_each_request_is_logged_in_one_line(server, views, log):
    get(server, "/")
    post(server, named(views))
    get(server, "/nothing-here")
    line = re.compile(r"^127\.0\.0\.1 (GET|POST) (\S+) (\d{3}) (\d+) (\d+\.\d{3})s$")
    parsed = [line.match(entry) for entry in log[-3:]]
    assert all(parsed), log[-3:]
    assert [(m[1], m[2], m[3]) for m in parsed] == [("GET", "/", "200"), ("POST", "/reconstruct", "200"),
                                                    ("GET", "/nothing-here", "404")]
    assert int(parsed[0][4]) == len(get(server, "/")[1])


# Case 1: the server deletes only its own result folders ----------------------------------------


def test_case_1_serve_prunes_only_its_own_folders(pipeline, views, tmp_path, monkeypatch):
    monkeypatch.setattr(serve, "KEEP_RESULTS", 2)
    out = tmp_path / "userfolder"
    mine = [out / f"project_{i:02d}" for i in range(1, 41)] + [out / ("a" * 32)]  # a name like a result's too
    for folder in mine:
        folder.mkdir(parents=True)
        (folder / "notes.txt").write_text("the user's")
    ids = []
    with serving(pipeline, out) as srv:
        for _ in range(4):
            status, result = post(srv, named(views))
            assert status == 200, result
            ids.append(result["id"])
    assert all((folder / "notes.txt").read_text() == "the user's" for folder in mine)
    results = sorted(p.name for p in out.iterdir() if (p / MARKER).is_file())
    assert results == sorted(ids[-2:])  # the two newest of its own, and nothing else deleted


# Case 5: a port or output folder the server cannot use ------------------------------------------


@pytest.mark.parametrize("port", ["99999", "-1"])
def test_case_5_a_port_out_of_range_is_refused_naming_it(ckpt, port, capsys):
    assert main(["serve", "--checkpoint", str(ckpt), "--port", port]) == 2
    assert f"--port {port} is not a port: choose one from 1 to 65535" in capsys.readouterr().err


def test_case_5_a_port_in_use_is_refused_naming_it(ckpt, capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where a server without --out makes its folder
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["serve", "--checkpoint", str(ckpt), "--port", str(port)]) == 2
    assert f"cannot listen on 127.0.0.1:{port}: port {port} is in use" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # the folder it made for results is gone with it


def test_a_server_without_an_output_folder_removes_its_own_only_if_empty(pipeline, views, tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with serving(pipeline, None) as srv:
        [made] = tmp_path.iterdir()
        assert srv.out_dir == made.resolve()
    assert not made.exists()
    with serving(pipeline, None) as srv:
        status, _ = post(srv, named(views))
        assert status == 200
    [kept] = tmp_path.iterdir()  # a result the user was told of stays, with its folder
    assert any((kept / rid / MARKER).exists() for rid in (p.name for p in kept.iterdir()))


def test_case_5_an_output_folder_that_is_a_file_is_refused(ckpt, tmp_path, capsys):
    file = tmp_path / "file"
    file.write_text("x")
    assert main(["serve", "--checkpoint", str(ckpt), "--port", "0", "--out", str(file / "out")]) == 2
    assert f"--out {file / 'out'} lies under {file}, which is a file" in capsys.readouterr().err


# Case 6: bounds on what a request may cost -------------------------------------------------------


def test_case_6_too_many_parts_are_refused_before_they_are_parsed(server, views):
    parts = [("front", "front.png", views["front"])] + [("x", "", b"")] * 2000
    code, result = post(server, parts)
    assert code == 413 and f"the upload has 2,001 parts, over the limit of {MAX_PARTS}" in result["error"], result


def test_case_6_uploads_beyond_the_limit_at_once_are_answered_429(server, views):
    for _ in range(MAX_UPLOADS):  # the uploads in progress, as two visitors' would hold them
        assert server.uploads.acquire(timeout=TIMEOUT)
    try:
        body, content_type = multipart(named(views))
        request = urllib.request.Request(server.url + "reconstruct", data=body,
                                         headers={"Content-Type": content_type})
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(request, timeout=TIMEOUT)
        assert refused.value.code == 429 and refused.value.headers["Retry-After"] == "5"
        assert f"busy with {MAX_UPLOADS} uploads" in json.loads(refused.value.read())["error"]
    finally:
        for _ in range(MAX_UPLOADS):
            server.uploads.release()
    assert post(server, named(views))[0] == 200


def test_case_6_connection_threads_are_bounded_and_the_server_answers_after(server):
    before = threading.active_count()
    idle = [socket.create_connection(server.server_address[:2], timeout=TIMEOUT) for _ in range(MAX_THREADS + 8)]
    time.sleep(1.0)  # time for the server to take what it will
    assert threading.active_count() - before <= MAX_THREADS
    for conn in idle:
        conn.close()
    status, page = get(server, "/")
    assert status == 200 and b"drop images here" in page


def test_case_13c_a_client_sending_a_body_over_the_limit_reads_the_413(server):
    host, port = server.server_address[:2]
    body = b"x" * (MAX_BODY_BYTES + 1024 * 1024)
    conn = http.client.HTTPConnection(host, port, timeout=TIMEOUT)
    conn.request("POST", "/reconstruct", body=body, headers={"Content-Type": "multipart/form-data; boundary=x"})
    response = conn.getresponse()  # the whole body was sent first: no broken pipe, no reset
    assert response.status == 413 and "over the limit of" in json.loads(response.read())["error"]
    conn.close()
