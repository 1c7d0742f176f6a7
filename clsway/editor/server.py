"""``clsway edit SCENE``: the wind-road editor, a page in the browser served from this process.

The standard library's threaded HTTP server: a few JSON requests a second from one page need
nothing more, and the editor then adds no dependency but tomlkit (comment-keeping TOML). It
listens on 127.0.0.1 unless told otherwise; every request must carry the token printed in the
URL (query ``token`` or header ``X-Clsway-Token``), a Host header naming this server and, where
the browser sends one, an Origin of this server, so that a page on another site cannot drive it.
The client never names a file: the server reads and writes only the scene it was started with,
and reads only the curve files that scene names (a wind's ``curve`` may be kept or cleared, never
changed to another file).
Bad JSON or an oversized request gets a 400 with a message, and the server keeps running.

API (JSON): ``GET /api/scene`` (the plan, the winds, the keys' reference, the file's digest),
``POST /api/evaluate`` ``{"winds"}`` (the loader's verdict and the winds' plan),
``POST /api/save`` ``{"winds", "digest"}``, ``POST /api/preview`` ``{"winds"}``,
``GET /api/preview``, ``POST /api/preview/cancel``.
"""
from __future__ import annotations

import dataclasses
import hmac
import json
import re
import secrets
import socket
import threading
import time
import webbrowser
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlparse

from ..errors import SceneError
from ..plan import forest_plan, wind_plan
from ..scene import WindSpec, WindStageSpec, load_scene, section_reference
from .document import SceneDocument, StaleFile
from .preview import Preview

MAX_BODY = 1 << 20  # bytes: a scene's winds are a few kB
# An oversized body up to this is read away before the refusal, so that a client still sending it
# reads the 400 rather than a broken pipe; a larger one is refused unread, and the connection closed.
DRAIN_LIMIT = 4 * MAX_BODY
STATIC = {"/": ("index.html", "text/html; charset=utf-8"), "/editor.js": ("editor.js", "text/javascript; charset=utf-8"),
          "/editor.css": ("editor.css", "text/css; charset=utf-8")}


class BadRequest(Exception):
    pass


def key_reference() -> dict:
    """Every key of a wind and of its stages, from the loader's declarations (docs/keys.md's text):
    the page builds its form, a new path and a new stage from it."""
    return {"wind": section_reference(WindSpec), "stage": section_reference(WindStageSpec)}


def refusal(exc: SceneError) -> dict:
    """The loader's verdict as the page shows it: its message, beside the key it refuses."""
    return {"ok": False, "error": str(exc), "field": exc.field}


class Editor:
    """The state behind the page: the scene document, its plan, the preview job."""

    def __init__(self, scene_path):
        self.path = Path(scene_path).resolve()
        self.document = SceneDocument(self.path)
        self.scene = load_scene(self.path)
        self.forest = forest_plan(self.scene)
        self.preview = Preview()
        self.lock = threading.Lock()

    def scene_json(self) -> dict:
        with self.lock:
            if self.document.changed_on_disk():  # edited elsewhere: a reload of the page shows that file
                self.document.reload()
                self.scene = load_scene(self.path)
                self.forest = forest_plan(self.scene)
        winds = self.document.winds()
        return {"name": self.scene.scene.name, "file": self.path.name, "digest": self.document.digest,
                "forest": self.forest, "winds": winds, "plan": wind_plan(self.scene, self.forest["trees"]),
                "keys": key_reference(), "fidelity": self.scene.scene.fidelity}

    def evaluate(self, winds) -> dict:
        try:
            scene = self.document.scene_with(winds)
        except SceneError as exc:
            return refusal(exc)
        return {"ok": True, "plan": wind_plan(scene, self.forest["trees"])}

    def save(self, winds, loaded_digest) -> tuple[int, dict]:
        with self.lock:
            try:
                new = self.document.save(winds, loaded_digest)
            except StaleFile as exc:
                return HTTPStatus.CONFLICT, {"ok": False, "error": str(exc), "stale": True}
            except SceneError as exc:
                return HTTPStatus.OK, refusal(exc)
            self.scene = load_scene(self.path)
            return HTTPStatus.OK, {"ok": True, "digest": new}

    def start_preview(self, winds) -> dict:
        try:
            scene = self.document.scene_with(winds)
        except SceneError as exc:
            return refusal(exc)
        reached = sorted({t for w in wind_plan(scene, self.forest["trees"]) for t in w["reached"]})
        self.preview.start(scene, reached)
        return {"ok": True, "trees": reached}


def make_handler(editor: Editor, token: str, hosts: set[str]):
    page = {path: resources.files("clsway.editor").joinpath("static", name).read_bytes() for path, (name, _) in STATIC.items()}
    page["/"] = page["/"].replace(b"{{TOKEN}}", token.encode())  # the page's own requests carry it

    class Handler(BaseHTTPRequestHandler):
        server_version = "clsway-edit"

        def log_message(self, format, *args):  # quiet: the terminal shows the URL and errors only
            pass

        def _send(self, status, body: bytes, kind: str = "application/json; charset=utf-8") -> None:
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Content-Security-Policy", "default-src 'self'; style-src 'self' 'unsafe-inline'")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, status, obj) -> None:
            self._send(status, json.dumps(obj).encode())

        def _refuse(self, status, message: str) -> None:
            self._json(status, {"ok": False, "error": message})

        def _allowed(self) -> bool:
            if self.headers.get("Host", "") not in hosts:
                self._refuse(HTTPStatus.FORBIDDEN, "this editor answers only to its own address (Host header)")
                return False
            origin = self.headers.get("Origin")
            if origin is not None and origin.removeprefix("http://") not in hosts:
                self._refuse(HTTPStatus.FORBIDDEN, f"requests from {origin} are refused (Origin header)")
                return False
            query = parse_qs(urlparse(self.path).query)
            given = self.headers.get("X-Clsway-Token") or (query.get("token") or [""])[0]
            if not hmac.compare_digest(given.encode(), token.encode()):
                self._refuse(HTTPStatus.FORBIDDEN, "missing or wrong token: open the URL `clsway edit` printed")
                return False
            return True

        def _body(self) -> dict:
            length = self.headers.get("Content-Length")
            if length is None or not re.fullmatch(r"[0-9]{1,12}", length):
                raise BadRequest("a request body needs a Content-Length")
            if int(length) > MAX_BODY:
                self.close_connection = True
                left = int(length) if int(length) <= DRAIN_LIMIT else 0
                while left > 0:
                    chunk = self.rfile.read(min(left, 1 << 16))
                    if not chunk:
                        break
                    left -= len(chunk)
                raise BadRequest(f"request body of {int(length):,} bytes: at most {MAX_BODY:,}")
            raw = self.rfile.read(int(length))
            try:
                body = json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise BadRequest(f"request body is not JSON: {exc}") from None
            if not isinstance(body, dict):
                raise BadRequest("request body must be a JSON object")
            return body

        @staticmethod
        def _winds(body: dict) -> list:
            winds = body.get("winds")
            if not isinstance(winds, list) or not all(isinstance(w, dict) for w in winds):
                raise BadRequest("'winds' must be a list of objects")
            return winds

        def do_GET(self):
            route = urlparse(self.path).path
            if route == "/favicon.ico" and self.headers.get("Host", "") in hosts:
                self.send_response(HTTPStatus.NO_CONTENT)  # browsers ask for it without the token
                self.end_headers()
                return
            if not self._allowed():
                return
            try:
                if route == "/api/scene":
                    self._json(HTTPStatus.OK, editor.scene_json())
                elif route in STATIC:
                    self._send(HTTPStatus.OK, page[route], STATIC[route][1])
                elif route == "/api/preview":
                    self._json(HTTPStatus.OK, editor.preview.status())
                else:
                    self._refuse(HTTPStatus.NOT_FOUND, f"no such page: {route}")
            except SceneError as exc:
                self._refuse(HTTPStatus.OK, str(exc))
            except Exception as exc:  # the server keeps running; the page shows the message
                self._refuse(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(exc).__name__}: {exc}")

        def do_POST(self):
            if not self._allowed():
                return
            route = urlparse(self.path).path
            try:
                body = self._body()
                if route == "/api/evaluate":
                    self._json(HTTPStatus.OK, editor.evaluate(self._winds(body)))
                elif route == "/api/save":
                    if not isinstance(body.get("digest"), str):
                        raise BadRequest("'digest' (the file's, as loaded) is required")
                    status, out = editor.save(self._winds(body), body["digest"])
                    self._json(status, out)
                elif route == "/api/preview":
                    self._json(HTTPStatus.OK, editor.start_preview(self._winds(body)))
                elif route == "/api/preview/cancel":
                    editor.preview.cancel()
                    self._json(HTTPStatus.OK, {"ok": True})
                else:
                    self._refuse(HTTPStatus.NOT_FOUND, f"no such request: {route}")
            except BadRequest as exc:
                self._refuse(HTTPStatus.BAD_REQUEST, str(exc))
            except SceneError as exc:  # a scene file edited elsewhere into one the loader refuses
                self._refuse(HTTPStatus.OK, str(exc))
            except Exception as exc:
                self._refuse(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(exc).__name__}: {exc}")

    return Handler


@dataclasses.dataclass
class Running:
    server: ThreadingHTTPServer
    thread: threading.Thread
    url: str
    token: str
    editor: Editor

    def stop(self) -> None:
        self.editor.preview.cancel()
        self.server.shutdown()
        self.server.server_close()


class ThreadingHTTPServer6(ThreadingHTTPServer):
    address_family = socket.AF_INET6


WILDCARDS = ("0.0.0.0", "", "::")


def host_headers(host: str, port: int) -> set[str]:
    """The Host (and Origin) values that name this server: its loopback names and ``host``; for a
    wildcard bind this machine's names and addresses too (a page on another site, even one whose
    name was rebound to this address, sends its own name and is refused)."""
    names = {"127.0.0.1", "localhost", "::1", host}
    if host in WILDCARDS:
        names |= {socket.gethostname(), socket.getfqdn()}
        for name in (socket.gethostname(), socket.getfqdn()):
            try:
                names |= {info[4][0] for info in socket.getaddrinfo(name, None)}
            except OSError:
                pass
    names -= set(WILDCARDS)
    out = set()
    for name in names:
        shown = f"[{name}]" if ":" in name else name
        out.add(f"{shown}:{port}")
        if port == 80:  # browsers leave the default port out
            out.add(shown)
    return out


def start(scene_path, port: int = 0, host: str = "127.0.0.1") -> Running:
    """Serve the editor for ``scene_path`` in a background thread (``port`` 0: any free one)."""
    editor = Editor(scene_path)
    token = secrets.token_urlsafe(18)
    server = (ThreadingHTTPServer6 if ":" in host else ThreadingHTTPServer)((host, port), None)
    server.daemon_threads = True
    bound = server.server_address[1]
    hosts = host_headers(host, bound)
    server.RequestHandlerClass = make_handler(editor, token, hosts)
    thread = threading.Thread(target=server.serve_forever, name="clsway-edit", daemon=True)
    thread.start()
    shown = "127.0.0.1" if host in ("127.0.0.1",) + WILDCARDS else (f"[{host}]" if ":" in host else host)
    return Running(server, thread, f"http://{shown}:{bound}/?token={token}", token, editor)


def serve(scene_path, port: int = 8765, host: str = "127.0.0.1", open_browser: bool = True, echo=print) -> None:
    """Run the editor until interrupted (the CLI's ``clsway edit``)."""
    if host not in ("127.0.0.1", "localhost", "::1"):
        echo(f"warning: listening on {host}: anyone who can reach this machine and has the URL can edit {scene_path}")
    running = start(scene_path, port, host)
    echo(f"clsway edit: {running.editor.path}\n  open {running.url}\n  (Ctrl+C to stop)")
    if open_browser:
        webbrowser.open(running.url)
    try:
        while running.thread.is_alive():
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        running.stop()
