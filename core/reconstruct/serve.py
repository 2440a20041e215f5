"""``recon serve``: a local web page where a person drops view images and gets the reconstruction.

Standard library only (``http.server``). What a visitor sends is bounded and checked before it
is used: the request's size, the number of files, that each is a decodable image of sane
dimensions, that its form field names a view. Nothing the visitor sends becomes a path: results
go to ``<out_dir>/<random id>/`` under fixed names, and only those names are served back. The
model is loaded once and runs one request at a time.
"""

from __future__ import annotations

import json
import re
import shutil
import tempfile
import threading
import uuid
from email.parser import BytesParser
from email.policy import HTTP
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Optional, Union

from ..contracts.errors import ReconError
from ..contracts.geometry import VIEW_NAMES
from ..data.images import read_image
from .export import HTML_FILE, OUTPUT_FILES, write_outputs
from .pipeline import ReconstructionPipeline

MAX_FILE_BYTES = 10 * 1024 * 1024
MAX_FILES = len(VIEW_NAMES)
MAX_BODY_BYTES = MAX_FILES * MAX_FILE_BYTES + 64 * 1024  # the images, plus room for the multipart framing
MAX_PIXELS = 16_000_000  # per image: a visitor's upload gets a tighter bomb guard than a local file
KEEP_RESULTS = 32  # older result folders are deleted, so the output folder cannot grow without bound
SOCKET_TIMEOUT_S = 30  # a client that stops sending cannot hold a thread forever
FORMATS = ("npy", "binvox", "obj", "html")

RESULT_PATH = re.compile(r"^/r/([0-9a-f]{32})/([A-Za-z_.]+)$")
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".json": "application/json", ".obj": "text/plain; charset=ascii"}


class UploadError(ReconError):
    """A request the server refuses; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: HTTPStatus = HTTPStatus.BAD_REQUEST):
        super().__init__(message)
        self.status = status


def parse_upload(content_type: str, body: bytes) -> dict[str, tuple[str, bytes]]:
    """A multipart form to ``{view: (file name as sent, bytes)}``; field names must be view names."""
    if not content_type.startswith("multipart/form-data"):
        raise UploadError(f"expected a multipart/form-data upload, got {content_type or 'no content type'!r}")
    message = BytesParser(policy=HTTP).parsebytes(
        b"Content-Type: " + content_type.encode("latin-1") + b"\r\n\r\n" + body
    )
    if not message.is_multipart():
        raise UploadError("the upload is not a valid multipart form")
    files: dict[str, tuple[str, bytes]] = {}
    for part in message.iter_parts():
        field = part.get_param("name", header="content-disposition")
        filename = part.get_filename() or "(unnamed file)"
        data = part.get_payload(decode=True) or b""
        if not data and part.get_filename() is None:
            continue  # an empty input of the form
        if field not in VIEW_NAMES:
            raise UploadError(
                f"unknown form field {field!r} (file {filename!r}); the fields are the views: {', '.join(VIEW_NAMES)}"
            )
        if field in files:
            raise UploadError(
                f"duplicate view name {field!r}: {files[field][0]!r} and {filename!r}; give each view once"
            )
        if len(data) > MAX_FILE_BYTES:
            raise UploadError(
                f"{filename!r} (view {field}) is {len(data):,} bytes, over the limit of {MAX_FILE_BYTES:,}",
                HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
            )
        files[field] = (filename, data)
    if not files:
        raise UploadError(f"no images in the upload; send one file per view ({', '.join(VIEW_NAMES)})")
    return files


class ReconServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, address: tuple[str, int], pipeline: ReconstructionPipeline, out_dir: Path):
        super().__init__(address, Handler)
        self.pipeline = pipeline
        self.out_dir = Path(out_dir).resolve()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.model_lock = threading.Lock()

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host}:{port}/"

    def reconstruct(self, files: dict[str, tuple[str, bytes]]) -> dict:
        images = {view: read_image(data, f"{name!r} (view {view})", MAX_PIXELS) for view, (name, data) in files.items()}
        rid = uuid.uuid4().hex
        with self.model_lock:
            rec = self.pipeline.reconstruct(images, name="upload")
            written = write_outputs(rec, self.out_dir / rid, FORMATS)
            self._prune()
        return {
            "id": rid,
            "views": list(rec.views),
            "threshold": rec.threshold,
            "occupied_voxels": int(rec.occupancy.sum()),
            "fusion_weights": rec.weights,
            "preprocessing": rec.notes,
            "viewer": f"/r/{rid}/{HTML_FILE}",
            "files": {name: f"/r/{rid}/{name}" for name in written},
        }

    def _prune(self) -> None:
        folders = sorted((p for p in self.out_dir.iterdir() if p.is_dir()), key=lambda p: p.stat().st_mtime)
        for old in folders[:-KEEP_RESULTS]:
            shutil.rmtree(old, ignore_errors=True)

    def result_file(self, path: str) -> Optional[Path]:
        """The file a result URL names, or None: only fixed output names inside a result folder."""
        match = RESULT_PATH.match(path)
        if not match or match.group(2) not in OUTPUT_FILES:
            return None
        file = self.out_dir / match.group(1) / match.group(2)
        return file if file.is_file() else None


class Handler(BaseHTTPRequestHandler):
    server: ReconServer
    timeout = SOCKET_TIMEOUT_S
    server_version = "recon-serve"

    def log_message(self, format, *args) -> None:  # quieter than stderr per request; tests stay clean
        pass

    def _send(self, status: HTTPStatus, body: bytes, content_type: str, extra: Optional[dict] = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        for key, value in (extra or {}).items():
            self.send_header(key, value)
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: HTTPStatus, obj) -> None:
        self._send(status, json.dumps(obj).encode("utf-8"), "application/json")

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        if path == "/":
            self._send(HTTPStatus.OK, page(self.server.pipeline).encode("utf-8"), "text/html; charset=utf-8")
            return
        file = self.server.result_file(path)
        if file is None:
            self._json(HTTPStatus.NOT_FOUND, {"error": "not found"})
            return
        download = {} if file.suffix == ".html" else {"Content-Disposition": f'attachment; filename="{file.name}"'}
        self._send(
            HTTPStatus.OK, file.read_bytes(), CONTENT_TYPES.get(file.suffix, "application/octet-stream"), download
        )

    def do_POST(self) -> None:
        try:
            if self.path != "/reconstruct":
                raise UploadError("not found", HTTPStatus.NOT_FOUND)
            self._json(
                HTTPStatus.OK, self.server.reconstruct(parse_upload(self.headers.get("Content-Type", ""), self._body()))
            )
        except UploadError as e:
            self.close_connection = True  # an unread body may be left on the socket
            self._json(e.status, {"error": str(e)})
        except ReconError as e:  # an image or view set the model refuses: the visitor can fix it
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(e)})
        except Exception:  # a bug: answer, then let the server log the traceback
            self._json(
                HTTPStatus.INTERNAL_SERVER_ERROR, {"error": "internal error; the server's log has the traceback"}
            )
            raise

    def _body(self) -> bytes:
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            raise UploadError("the upload needs a Content-Length", HTTPStatus.LENGTH_REQUIRED) from None
        if length > MAX_BODY_BYTES or length < 0:
            raise UploadError(
                f"the upload is {length:,} bytes, over the limit of {MAX_BODY_BYTES:,} "
                f"({MAX_FILES} images of at most {MAX_FILE_BYTES:,} bytes)",
                HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
            )
        return self.rfile.read(length)


def make_server(
    pipeline: ReconstructionPipeline,
    host: str = "127.0.0.1",
    port: int = 8000,
    out_dir: Optional[Union[str, Path]] = None,
) -> ReconServer:
    """A server bound to ``(host, port)`` (port 0: any free port); run it with ``serve_forever()``."""
    return ReconServer(
        (host, port), pipeline, Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="recon-serve-"))
    )


def serve(
    checkpoint: Union[str, Path], host: str = "127.0.0.1", port: int = 8000, out_dir: Optional[Union[str, Path]] = None
) -> None:
    server = make_server(ReconstructionPipeline.from_checkpoint(checkpoint), host, port, out_dir)
    print(f"recon serve: {server.url} (results in {server.out_dir}; Ctrl-C stops)")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


def page(pipeline: ReconstructionPipeline) -> str:
    views = list(pipeline.trained_views)
    inputs = "".join(f'<label>{v} <input type="file" name="{v}" accept="image/*"></label><br>' for v in views)
    return (
        _PAGE.replace("{{INPUTS}}", inputs)
        .replace("{{VIEWS}}", json.dumps(views))
        .replace("{{MAX_MB}}", str(MAX_FILE_BYTES // (1024 * 1024)))
    )


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>recon</title>
<style>
body{font-family:sans-serif;margin:24px;max-width:1200px}
#drop{border:2px dashed #888;padding:24px;margin:12px 0;text-align:center}
#drop.over{background:#eef}
#error{color:#b00;white-space:pre-wrap}
iframe{width:100%;height:640px;border:1px solid #ccc}
</style></head><body>
<h1>recon: reconstruct from your images</h1>
<p>Drop your view images here: files named by view (front.png, left.jpg, ...) go to that view,
others fill the views in order. At most {{MAX_MB}} MB each.</p>
<form id="form">
<div id="drop">drop images here</div>
{{INPUTS}}
<button type="submit">Reconstruct</button>
</form>
<p id="error"></p><div id="result"></div>
<script>
const VIEWS = {{VIEWS}};
const form = document.getElementById('form'), drop = document.getElementById('drop');
const input = v => form.querySelector('input[name="' + v + '"]');
drop.ondragover = e => { e.preventDefault(); drop.classList.add('over'); };
drop.ondragleave = () => drop.classList.remove('over');
drop.ondrop = e => {
  e.preventDefault(); drop.classList.remove('over');
  const files = [...e.dataTransfer.files], rest = [];
  for (const f of files) {
    const stem = f.name.replace(/\\.[^.]*$/, '').toLowerCase();
    if (VIEWS.includes(stem)) put(stem, f); else rest.push(f);
  }
  for (const f of rest) { const v = VIEWS.find(v => !input(v).files.length); if (v) put(v, f); }
};
function put(view, file) { const dt = new DataTransfer(); dt.items.add(file); input(view).files = dt.files; }
form.onsubmit = async e => {
  e.preventDefault();
  const err = document.getElementById('error'), out = document.getElementById('result');
  err.textContent = 'reconstructing...'; out.textContent = '';
  const resp = await fetch('/reconstruct', {method: 'POST', body: new FormData(form)});
  const data = await resp.json();
  if (!resp.ok) { err.textContent = data.error; return; }
  err.textContent = '';
  const p = document.createElement('p');
  p.textContent = data.occupied_voxels + ' voxels at p >= ' + data.threshold + '; weights: ' +
    Object.entries(data.fusion_weights || {}).map(([v, w]) => v + ' ' + w.toFixed(3)).join(', ') + '. Download: ';
  for (const name of ['model.binvox', 'model.obj', 'voxels.npy', 'probabilities.npy']) {
    const a = document.createElement('a'); a.href = data.files[name]; a.textContent = name; a.download = name;
    p.append(a, ' ');
  }
  const frame = document.createElement('iframe'); frame.src = data.viewer;
  out.append(p, frame);
};
</script></body></html>
"""
