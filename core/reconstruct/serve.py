"""``recon serve``: a local web page where a person drops view images and gets the reconstruction.

Standard library only (``http.server``). What a visitor sends is bounded before it is used: the
body's size (413, said before the body is read, and the body then drained so the client reads
the answer rather than a reset), the number of multipart parts (413, counted before any is
parsed), the uploads in progress at once (429) and the connection threads (more connections wait
in the listen backlog). Each file is checked to be a decodable image of sane dimensions whose
form field names a view. Nothing the visitor sends becomes a path: results go to
``<out_dir>/<random id>/`` under fixed names, beside a marker file that says the folder is the
server's, and only those names are served back and only those folders pruned. The model is
loaded once and runs one request at a time; the memory a request used is handed back to the
system when it ends. Each request is logged in one line: client, method, path, status, size of
the answer and the time until it was ready.
"""

from __future__ import annotations

import errno
import html
import json
import re
import shutil
import socket
import sys
import tempfile
import threading
import time
import uuid
from email.parser import BytesHeaderParser
from email.policy import HTTP
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence, Union

from ..contracts.cameras import Camera
from ..contracts.errors import ReconError
from ..contracts.geometry import VIEW_NAMES
from ..data.images import fit_camera, fit_square, read_image
from ..run.host_memory import release_freed_memory
from .export import FORMATS, HTML_FILE, OUTPUT_FILES, check_output_folder, write_outputs
from .pipeline import ReconstructionPipeline

MAX_FILE_BYTES = 10 * 1024 * 1024
MAX_FILES = len(VIEW_NAMES)
MAX_BODY_BYTES = MAX_FILES * MAX_FILE_BYTES + 64 * 1024  # the images, plus room for the multipart framing
MAX_VIEWS = 24  # a camera-reading model takes up to R2N2's 24 renderings, within the same body limit
MAX_PARTS = MAX_VIEWS + 2  # one part per view and the cameras file; one more for another client's extra field
CAMERAS_FIELD = "cameras"  # a JSON file: each uploaded image's camera, by its file name or stem
MAX_PART_HEADER_BYTES = 8 * 1024
MAX_PIXELS = 16_000_000  # per image: a visitor's upload gets a tighter bomb guard than a local file
MAX_UPLOADS = 2  # uploads read, decoded and reconstructed at once; more are answered 429
MAX_THREADS = 16  # connections handled at once; more wait in the listen backlog
DRAIN_BYTES = 2 * MAX_BODY_BYTES  # a refused body is read and dropped up to this, so the client sees the answer
KEEP_RESULTS = 32  # older result folders are deleted, so the output folder cannot grow without bound
SOCKET_TIMEOUT_S = 30  # a client that stops sending cannot hold a thread forever
RETRY_AFTER_S = 5
MARKER = ".recon-serve"  # in each result folder: the folders the server may prune are the ones holding it

RESULT_PATH = re.compile(r"^/r/([0-9a-f]{32})/([A-Za-z_.]+)$")
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".json": "application/json", ".obj": "text/plain; charset=ascii"}


class UploadError(ReconError):
    """A request the server refuses; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: HTTPStatus = HTTPStatus.BAD_REQUEST):
        super().__init__(message)
        self.status = status


class PortError(ReconError):
    """An address or port the server cannot listen on."""


def _headers(block: bytes):
    return BytesHeaderParser(policy=HTTP).parsebytes(block + b"\r\n\r\n")


def _boundary(content_type: str) -> bytes:
    header = _headers(b"Content-Type: " + content_type.encode("latin-1", "replace"))
    boundary = header.get_param("boundary") if header.get_content_type() == "multipart/form-data" else None
    if not boundary:
        got = content_type or "no content type"
        raise UploadError(f"expected a multipart/form-data upload with a boundary, got {got!r}")
    return boundary.encode("latin-1", "replace")


def _parts(body: bytes, boundary: bytes):
    """``(headers, payload)`` of each part; the parts are counted first, so a body of many tiny
    parts costs one pass over its bytes, not a parse of each."""
    delimiter = b"--" + boundary
    parts = body.count(delimiter) - 1  # the last delimiter closes the form
    if parts > MAX_PARTS:
        raise UploadError(
            f"the upload has {parts:,} parts, over the limit of {MAX_PARTS}; send one file per view",
            HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
        )
    view = memoryview(body)
    start = body.find(delimiter)
    while start >= 0 and body[start + len(delimiter):start + len(delimiter) + 2] == b"\r\n":
        head_start = start + len(delimiter) + 2
        head_end = body.find(b"\r\n\r\n", head_start, head_start + MAX_PART_HEADER_BYTES)
        end = body.find(b"\r\n" + delimiter, head_start)
        if head_end < 0 or end < 0 or head_end > end:
            raise UploadError("the upload is not a valid multipart form (a part without headers or end)")
        yield _headers(bytes(view[head_start:head_end])), bytes(view[head_end + 4:end])
        start = end + 2


def parse_upload(content_type: str, body: bytes,
                 fields: Sequence[str] = VIEW_NAMES) -> dict[str, tuple[str, bytes]]:
    """A multipart form to ``{field: (file name as sent, bytes)}``; field names must be ``fields``
    (the model's views) or the cameras file's."""
    files: dict[str, tuple[str, bytes]] = {}
    for headers, data in _parts(body, _boundary(content_type)):
        field = headers.get_param("name", header="content-disposition")
        sent_name = headers.get_filename()
        if not data and not sent_name:
            continue  # an input of the form left empty
        filename = sent_name or "(unnamed file)"
        if field not in fields and field != CAMERAS_FIELD:
            raise UploadError(
                f"unknown form field {field!r} (file {filename!r}); the fields are the views: {', '.join(fields)}, "
                f"and {CAMERAS_FIELD}"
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
    if not set(files) - {CAMERAS_FIELD}:
        raise UploadError(f"no images in the upload; send one file per view ({', '.join(fields)})")
    return files


def uploaded_cameras(files: dict[str, tuple[str, bytes]]) -> Optional[dict[str, Mapping]]:
    """Each uploaded view's camera from the cameras file, by the image's file name or stem, or its view."""
    if CAMERAS_FIELD not in files:
        return None
    name, data = files[CAMERAS_FIELD]
    try:
        raw = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UploadError(f"the cameras file {name!r} is not valid JSON: {e}") from e
    if not isinstance(raw, dict):
        raise UploadError(f"the cameras file {name!r} must map each image's file name to its camera")
    cameras = {}
    for view, (sent, _) in files.items():
        if view == CAMERAS_FIELD:
            continue
        keys = [k for k in (sent, Path(sent).stem, view) if k in raw]
        if not keys:
            raise UploadError(f"the cameras file {name!r} has no camera for {sent!r} (view {view}); name each "
                              "image's camera by its file name or stem")
        cameras[view] = raw[keys[0]]
    return cameras


class ReconServer(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = MAX_THREADS

    def __init__(self, address: tuple[str, int], pipeline: ReconstructionPipeline, out_dir: Path,
                 log: Optional[Callable[[str], None]] = None, temporary: bool = False):
        # Set before binding: a bind that fails calls server_close, which removes a temporary out_dir.
        self.out_dir = Path(out_dir).resolve()
        self.temporary = temporary  # out_dir is a folder made for this server, removed if left empty
        super().__init__(address, Handler)
        self.pipeline = pipeline
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.log = log or (lambda line: None)
        self.model_lock = threading.Lock()
        self.uploads = threading.BoundedSemaphore(MAX_UPLOADS)
        self.threads = threading.BoundedSemaphore(MAX_THREADS)
        self.stopping = threading.Event()

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host}:{port}/"

    def process_request(self, request, client_address) -> None:
        # Waiting here keeps further connections in the listen backlog, so the threads stay
        # bounded; the short waits let shutdown() stop the loop meanwhile.
        while not self.threads.acquire(timeout=0.25):
            if self.stopping.is_set():
                self.shutdown_request(request)
                return
        super().process_request(request, client_address)

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.threads.release()

    def shutdown(self) -> None:
        self.stopping.set()
        super().shutdown()

    def server_close(self) -> None:
        super().server_close()
        if self.temporary:
            _remove_if_empty(self.out_dir)

    def reconstruct(self, files: dict[str, tuple[str, bytes]]) -> dict:
        pipe = self.pipeline
        cameras = uploaded_cameras(files)
        # Each image shrinks to the model's size as soon as it is decoded, so one full-size decode
        # at a time is held, not five (and its camera with it).
        images, fitted = {}, {}
        for view, (name, data) in files.items():
            if view == CAMERAS_FIELD:
                continue
            image = read_image(data, f"{name!r} (view {view})", MAX_PIXELS)
            if cameras is not None:
                camera = Camera.from_json(cameras[view], f"the camera of {name!r} (view {view})")
                fitted[view] = fit_camera(camera, *image.rgb.shape[:2], pipe.image_size, pipe.aspect)
            images[view] = fit_square(image, pipe.image_size, pipe.aspect)
        rid = uuid.uuid4().hex
        with self.model_lock:
            rec = pipe.reconstruct(images, name="upload", cameras=fitted if cameras is not None else None)
            folder = self.out_dir / rid
            folder.mkdir()
            (folder / MARKER).write_text("a result of recon serve; the server deletes it when newer ones replace it\n")
            written = write_outputs(rec, folder, FORMATS)
            self._prune()
        return {
            "id": rid,
            "views": list(rec.views),
            "inputs": dict(zip(rec.views, (files[v][0] for v in files if v != CAMERAS_FIELD))),
            "threshold": rec.threshold,
            "occupied_voxels": int(rec.occupancy.sum()),
            "resolution": int(rec.occupancy.shape[0]),
            "fusion_weights": rec.weights,
            "preprocessing": rec.notes,
            "viewer": f"/r/{rid}/{HTML_FILE}",
            "files": {name: f"/r/{rid}/{name}" for name in written},
        }

    def _prune(self) -> None:
        """Delete all but the newest :data:`KEEP_RESULTS` result folders: only folders this server
        wrote (a result id holding the marker), whatever else the output folder holds."""
        results = [p for p in self.out_dir.iterdir()
                   if re.fullmatch("[0-9a-f]{32}", p.name) and (p / MARKER).is_file()]
        results.sort(key=lambda p: (p / MARKER).stat().st_mtime_ns)
        for old in results[:-KEEP_RESULTS]:
            shutil.rmtree(old, ignore_errors=True)

    def result_file(self, path: str) -> Optional[Path]:
        """The file a result URL names, or None: only fixed output names inside a result folder."""
        match = RESULT_PATH.match(path)
        if not match or match.group(2) not in OUTPUT_FILES:
            return None
        file = self.out_dir / match.group(1) / match.group(2)
        return file if file.is_file() and (file.parent / MARKER).is_file() else None


class Handler(BaseHTTPRequestHandler):
    server: ReconServer
    timeout = SOCKET_TIMEOUT_S
    server_version = "recon-serve"

    def parse_request(self) -> bool:
        self.started = time.perf_counter()
        return super().parse_request()

    def log_request(self, code="-", size="-") -> None:
        elapsed = time.perf_counter() - getattr(self, "started", time.perf_counter())
        path = re.sub(r"[^\x21-\x7e]", "?", getattr(self, "path", "-"))[:200]  # nothing a visitor sends forges a line
        status = int(code) if isinstance(code, int) else code
        self.server.log(f"{self.client_address[0]} {self.command or '-'} {path} {status} {size} {elapsed:.3f}s")

    def log_message(self, format, *args) -> None:  # the one line per request is log_request's
        pass

    def _send(self, status: HTTPStatus, body: bytes, content_type: str, extra: Optional[dict] = None) -> None:
        self.send_response_only(status)
        self.send_header("Server", self.version_string())
        self.send_header("Date", self.date_time_string())
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        for key, value in (extra or {}).items():
            self.send_header(key, value)
        # Logged before the body goes, so a client's next request cannot be logged ahead of this one.
        self.log_request(status, len(body))
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: HTTPStatus, obj, extra: Optional[dict] = None) -> None:
        self._send(status, json.dumps(obj).encode("utf-8"), "application/json", extra)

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

    def handle_expect_100(self) -> bool:
        # A client that asks first (curl does, for large bodies) is told the limit before it sends.
        try:
            self._length()
        except UploadError as e:
            self._refuse(e)
            return False
        return super().handle_expect_100()

    def do_POST(self) -> None:
        try:
            if self.path != "/reconstruct":
                raise UploadError("not found", HTTPStatus.NOT_FOUND)
            length = self._length()
            if not self.server.uploads.acquire(blocking=False):
                raise UploadError(
                    f"the server is busy with {MAX_UPLOADS} uploads; try again in a few seconds",
                    HTTPStatus.TOO_MANY_REQUESTS,
                )
            try:
                files = parse_upload(self.headers.get("Content-Type", ""), self.rfile.read(length),
                                     self.server.pipeline.trained_views)
                self._json(HTTPStatus.OK, self.server.reconstruct(files))
            finally:
                self.server.uploads.release()
                files = None  # the upload's bytes go before its memory is handed back
                release_freed_memory()
        except UploadError as e:
            self._refuse(e)
        except ReconError as e:  # an image or view set the model refuses: the visitor can fix it
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(e)})
        except Exception:  # a bug: answer, then let the server log the traceback
            self._json(
                HTTPStatus.INTERNAL_SERVER_ERROR, {"error": "internal error; the server's log has the traceback"}
            )
            raise

    def _length(self) -> int:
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
        return length

    def _refuse(self, e: UploadError) -> None:
        """Answer ``e``, then read and drop what the client still sends of its body (up to
        :data:`DRAIN_BYTES`): closing on unread data would reset the connection, and the client
        would see a broken pipe instead of the answer."""
        extra = {"Connection": "close"}
        if e.status == HTTPStatus.TOO_MANY_REQUESTS:
            extra["Retry-After"] = str(RETRY_AFTER_S)
        self.close_connection = True
        self._json(e.status, {"error": str(e)}, extra)
        left = DRAIN_BYTES
        try:
            self.wfile.flush()
            self.connection.shutdown(socket.SHUT_WR)
            self.connection.settimeout(RETRY_AFTER_S)
            while left > 0 and (chunk := self.rfile.read1(min(left, 1 << 16))):
                left -= len(chunk)
        except OSError:
            pass  # the client closed or went quiet: nothing more to drop


def check_port(port: int) -> int:
    if not 0 <= port <= 65535:
        raise PortError(f"--port {port} is not a port: choose one from 1 to 65535 (0: any free port)")
    return port


def make_server(
    pipeline: ReconstructionPipeline,
    host: str = "127.0.0.1",
    port: int = 8000,
    out_dir: Optional[Union[str, Path]] = None,
    log: Optional[Callable[[str], None]] = None,
) -> ReconServer:
    """A server bound to ``(host, port)`` (port 0: any free port); run it with ``serve_forever()``.
    ``log`` receives one line per request (default: none)."""
    check_port(port)
    out = check_output_folder(Path(out_dir)) if out_dir else Path(tempfile.mkdtemp(prefix="recon-serve-"))
    try:
        return ReconServer((host, port), pipeline, out, log, temporary=not out_dir)
    except OSError as e:
        hint = (f"port {port} is in use (another server?); choose another with --port, or --port 0 for any free one"
                if e.errno == errno.EADDRINUSE else f"{e.strerror or e}; check --host and --port")
        raise PortError(f"cannot listen on {host}:{port}: {hint}") from e


def _remove_if_empty(folder: Path) -> None:
    """The server's own temporary folder, once no result is left in it (results stay where it said)."""
    try:
        folder.rmdir()
    except OSError:  # not empty, or already gone
        pass


def serve(
    checkpoint: Union[str, Path], host: str = "127.0.0.1", port: int = 8000, out_dir: Optional[Union[str, Path]] = None,
    precision: Optional[str] = None,
) -> None:
    check_port(port)  # what can be checked before the model loads
    if out_dir:
        check_output_folder(Path(out_dir))
    pipeline = ReconstructionPipeline.from_checkpoint(checkpoint, precision=precision)
    server = make_server(pipeline, host, port, out_dir, log=lambda line: print(line, file=sys.stderr, flush=True))
    print(f"recon serve: {server.url} (results in {server.out_dir}; the model in {pipeline.precision.describe()}; "
          "Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


def page(pipeline: ReconstructionPipeline) -> str:
    views = list(pipeline.trained_views)
    inputs = "".join(
        f'<div class="view"><label>{v}<br><input type="file" name="{v}" accept="image/*"></label>'
        f'<img id="thumb-{v}" alt=""></div>' for v in views
    )
    if pipeline.model.fuser.uses_cameras:
        inputs += (f'<div class="view"><label>cameras: a JSON file of each image\'s camera by its file name '
                   f'(docs/cameras.md)<br><input type="file" name="{CAMERAS_FIELD}" accept=".json,application/json">'
                   "</label></div>")
    return (
        _PAGE.replace("{{INPUTS}}", inputs)
        .replace("{{VIEWS}}", json.dumps(views))
        .replace("{{MODEL}}", html.escape(
            f"{', '.join(views)}; {pipeline.image_size} px; {pipeline.model.resolution}^3 voxels; "
            f"threshold {pipeline.threshold:g}"))
        .replace("{{MAX_MB}}", str(MAX_FILE_BYTES // (1024 * 1024)))
    )


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>recon</title>
<style>
body{font-family:sans-serif;margin:24px;max-width:1200px}
#drop{border:2px dashed #888;padding:24px;margin:12px 0;text-align:center}
#drop.over{background:#eef}
#error{color:#b00;white-space:pre-wrap}
.views{display:flex;gap:12px;flex-wrap:wrap}
.view{width:150px}
.view img{width:128px;height:128px;object-fit:contain;border:1px solid #ccc;margin-top:4px;image-rendering:pixelated}
.view img:not([src]){visibility:hidden}
#files a{margin-right:12px}
iframe{width:100%;height:640px;border:1px solid #ccc}
</style></head><body>
<h1>recon: reconstruct from your images</h1>
<p>The model takes the views {{MODEL}}.</p>
<p>Drop your view images here: files named by view (front.png, left.jpg, ...) go to that view,
others fill the views in order. At most {{MAX_MB}} MB each.</p>
<form id="form">
<div id="drop">drop images here</div>
<div class="views">{{INPUTS}}</div>
<button type="submit">Reconstruct</button>
</form>
<p id="error"></p><div id="result"></div>
<script>
const VIEWS = {{VIEWS}};
const form = document.getElementById('form'), drop = document.getElementById('drop');
const input = v => form.querySelector('input[name="' + v + '"]');
function thumb(v) {
  const img = document.getElementById('thumb-' + v), f = input(v).files[0];
  if (img.src) URL.revokeObjectURL(img.src);
  if (f) img.src = URL.createObjectURL(f); else img.removeAttribute('src');
}
for (const v of VIEWS) input(v).onchange = () => thumb(v);
drop.ondragover = e => { e.preventDefault(); drop.classList.add('over'); };
drop.ondragleave = () => drop.classList.remove('over');
drop.ondrop = e => {
  e.preventDefault(); drop.classList.remove('over');
  const files = [...e.dataTransfer.files], rest = [];
  const cameras = form.querySelector('input[name="cameras"]');
  for (const f of files) {
    if (cameras && /\\.json$/i.test(f.name)) {
      const dt = new DataTransfer(); dt.items.add(f); cameras.files = dt.files; continue;
    }
    const stem = f.name.replace(/\\.[^.]*$/, '').toLowerCase();
    if (VIEWS.includes(stem)) put(stem, f); else rest.push(f);
  }
  for (const f of rest) { const v = VIEWS.find(v => !input(v).files.length); if (v) put(v, f); }
};
function put(view, file) {
  const dt = new DataTransfer(); dt.items.add(file); input(view).files = dt.files; thumb(view);
}
form.onsubmit = async e => {
  e.preventDefault();
  const err = document.getElementById('error'), out = document.getElementById('result');
  err.textContent = 'reconstructing...'; out.textContent = '';
  const resp = await fetch('/reconstruct', {method: 'POST', body: new FormData(form)});
  const data = await resp.json();
  if (!resp.ok) { err.textContent = data.error; return; }
  err.textContent = '';
  const summary = document.createElement('p');
  summary.textContent = data.occupied_voxels + ' of ' + data.resolution ** 3 + ' voxels occupied at p >= ' +
    data.threshold + '. ' + data.views.map(v => v + ' <- ' + data.inputs[v] +
    (data.fusion_weights ? ' (weight ' + data.fusion_weights[v].toFixed(3) + ')' : '')).join(', ') + '.';
  const links = document.createElement('p'); links.id = 'files'; links.append('Download: ');
  for (const [name, url] of Object.entries(data.files)) {
    const a = document.createElement('a'); a.href = url; a.textContent = name; a.download = name; links.append(a);
  }
  const frame = document.createElement('iframe'); frame.src = data.viewer;
  out.append(summary, links, frame);
};
</script></body></html>
"""
