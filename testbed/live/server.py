"""The live view's web server: the standard library's threading HTTP server, loopback by default.

Endpoints (nothing else is served; every other method is refused):

* ``GET /``: the page; ``GET /static/NAME``: its script and style sheet (package files);
* ``GET /events``: a Server-Sent Events stream of JSON messages, ``setup`` (robots, image size,
  floor grid, landmarks, bound), ``history`` (the charts so far), ``state`` (about ten a second),
  ``frame`` (a new JPEG and the markers drawn over it) and ``ended``;
* ``GET /frame.jpg?i=INDEX``: that frame's JPEG (or the newest);
* ``POST /stop``: the only request that changes anything. It ends the run through the same path
  as Ctrl-C (:meth:`testbed.live.view.LiveView.request_stop`) and can do nothing else to the
  robots. It must carry the header ``X-Live-Stop: 1``, which a page of another origin cannot
  send without a CORS preflight this server never grants; and a request whose Host or Origin is
  not this server (a DNS-rebinding page) is refused.
"""

from __future__ import annotations

import collections
import ipaddress
import queue
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

from testbed.errors import TestbedError

#: Files the page needs, with their content types.
STATIC = {"index.html": "text/html; charset=utf-8", "live.js": "text/javascript; charset=utf-8",
          "live.css": "text/css; charset=utf-8"}
#: Messages a slow page may fall behind by before the oldest are dropped.
CLIENT_QUEUE = 64
#: JPEG frames kept, so a page fetching the image of a frame message a little late still gets it.
FRAMES_KEPT = 4
STOP_HEADER = "X-Live-Stop"


class LiveError(TestbedError):
    """The live view's server could not start (port in use, bad host)."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine's loopback."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def static_file(name: str) -> bytes:
    return (resources.files("testbed.live") / "static" / name).read_bytes()


class LiveServer:
    """Serves one :class:`~testbed.live.view.LiveView` on ``host:port`` (0: any free port)."""

    def __init__(self, view, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.view = view
        self.host = host
        self.loopback = is_loopback(host)
        handler = type("Handler", (_Handler,), {"live": self})
        try:
            self.httpd = ThreadingHTTPServer((host, int(port)), handler)
        except OSError as error:
            raise LiveError(f"--live-port {port}: cannot serve on {host}:{port} ({error.strerror or error}); "
                            "choose another port, or --live-port 0 for any free one") from None
        self.httpd.daemon_threads = True
        self.port = int(self.httpd.server_address[1])
        shown = "127.0.0.1" if host in ("", "0.0.0.0") else host
        self.url = f"http://{'[' + shown + ']' if ':' in shown else shown}:{self.port}/"
        self._clients: list[queue.Queue] = []
        self._clients_lock = threading.Lock()
        self._frames: collections.OrderedDict = collections.OrderedDict()
        self._frames_lock = threading.Lock()
        self.stop_posts = 0
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="live-server", daemon=True)
        self._thread.start()

    # -- the view's side -----------------------------------------------------------------------

    def broadcast(self, event: str, text: str) -> None:
        with self._clients_lock:
            clients = list(self._clients)
        for q in clients:
            try:
                q.put_nowait((event, text))
            except queue.Full:  # a page that stopped reading: drop its oldest message
                try:
                    q.get_nowait()
                    q.put_nowait((event, text))
                except (queue.Empty, queue.Full):
                    pass

    def put_frame(self, index: int, jpeg: bytes) -> None:
        with self._frames_lock:
            self._frames[index] = jpeg
            while len(self._frames) > FRAMES_KEPT:
                self._frames.popitem(last=False)

    def frame(self, index: int | None) -> bytes | None:
        with self._frames_lock:
            if not self._frames:
                return None
            if index is not None and index in self._frames:
                return self._frames[index]
            return next(reversed(self._frames.values()))

    def subscribe(self) -> queue.Queue:
        q: queue.Queue = queue.Queue(maxsize=CLIENT_QUEUE)
        with self._clients_lock:
            self._clients.append(q)
            self.view.clients = len(self._clients)
        return q

    def unsubscribe(self, q: queue.Queue) -> None:
        with self._clients_lock:
            if q in self._clients:
                self._clients.remove(q)
            self.view.clients = len(self._clients)

    def close(self) -> None:
        with self._clients_lock:
            clients = list(self._clients)
        for q in clients:
            try:
                q.put_nowait(None)
            except queue.Full:
                pass
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(timeout=2.0)


class _Handler(BaseHTTPRequestHandler):
    live: LiveServer
    server_version = "testbed-live"

    def log_message(self, format, *args) -> None:  # noqa: A002 - the standard library's name
        pass  # the run's terminal is for the run

    # -- checks ----------------------------------------------------------------------------------

    def _host_ok(self) -> bool:
        """On loopback, only requests addressed to this server by a loopback name (a page of
        another site that rebinds its name to 127.0.0.1 sends its own name as Host)."""
        if not self.live.loopback:
            return True
        host = self.headers.get("Host", "")
        name, _, port = host.rpartition(":") if not host.endswith("]") else (host, "", "")
        return is_loopback(name or host) and (not port or port == str(self.live.port))

    def _refuse(self, status: HTTPStatus, text: str) -> None:
        body = (text + "\n").encode()
        self.send_response(status)
        self.send_header("Content-Type", "text/plain; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def _send(self, body: bytes, content_type: str, status: HTTPStatus = HTTPStatus.OK) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        self.wfile.write(body)

    # -- methods ---------------------------------------------------------------------------------

    def do_GET(self) -> None:  # noqa: N802 - the standard library's name
        if not self._host_ok():
            return self._refuse(HTTPStatus.FORBIDDEN, "wrong Host for the live view")
        url = urlsplit(self.path)
        path = url.path
        if path in ("/", "/index.html"):
            return self._send(static_file("index.html"), STATIC["index.html"])
        if path.startswith("/static/") and path[len("/static/"):] in STATIC:
            name = path[len("/static/"):]
            return self._send(static_file(name), STATIC[name])
        if path == "/frame.jpg":
            wanted = parse_qs(url.query).get("i", [None])[0]
            jpeg = self.live.frame(int(wanted) if wanted and wanted.lstrip("-").isdigit() else None)
            if jpeg is None:
                return self._refuse(HTTPStatus.NOT_FOUND, "no frame yet")
            return self._send(jpeg, "image/jpeg")
        if path == "/events":
            return self._events()
        return self._refuse(HTTPStatus.NOT_FOUND, "not here: the live view is at /")

    def do_POST(self) -> None:  # noqa: N802
        if urlsplit(self.path).path != "/stop":
            return self._refuse(HTTPStatus.METHOD_NOT_ALLOWED, "the only request that changes anything is POST /stop")
        if not self._host_ok():
            return self._refuse(HTTPStatus.FORBIDDEN, "wrong Host for the live view")
        origin = self.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != self.headers.get("Host", ""):
            return self._refuse(HTTPStatus.FORBIDDEN, "a page of another origin cannot stop the run")
        if self.headers.get(STOP_HEADER) != "1":
            return self._refuse(HTTPStatus.BAD_REQUEST, f"POST /stop needs the header {STOP_HEADER}: 1")
        length = int(self.headers.get("Content-Length") or 0)
        if length:
            self.rfile.read(min(length, 1024))
        self.live.stop_posts += 1
        told = self.live.view.request_stop()
        self._send(b'{"stopping": true, "told": ' + (b"true" if told else b"false") + b"}", "application/json",
                   HTTPStatus.ACCEPTED)

    def do_PUT(self) -> None:  # noqa: N802
        self._refuse(HTTPStatus.METHOD_NOT_ALLOWED, "the only request that changes anything is POST /stop")

    do_DELETE = do_PATCH = do_OPTIONS = do_PUT

    def _events(self) -> None:
        q = self.live.subscribe()
        try:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            for event, text in self.live.view.greeting():
                self._event(event, text)
            while True:
                try:
                    item = q.get(timeout=10.0)
                except queue.Empty:
                    self.wfile.write(b": still here\n\n")
                    self.wfile.flush()
                    continue
                if item is None:
                    return
                self._event(*item)
        except (BrokenPipeError, ConnectionResetError, OSError):
            return  # the page went away
        finally:
            self.live.unsubscribe(q)

    def _event(self, event: str, text: str) -> None:
        self.wfile.write(f"event: {event}\ndata: {text}\n\n".encode())
        self.wfile.flush()
