"""``--live``, ``--live-port`` and ``--live-host`` for the commands that run robots or a camera."""

from __future__ import annotations

import contextlib
import sys

from testbed.errors import ConfigurationError

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"


def add_live_arguments(parser) -> None:
    group = parser.add_argument_group("live view")
    group.add_argument("--live", action="store_true",
                       help="serve a live view of the run to a browser (camera with the detections, formation "
                            "errors against the bound, delays, links) with a button that stops every robot as "
                            "Ctrl-C does; the address is printed when the run starts")
    group.add_argument("--live-port", type=int, default=DEFAULT_PORT, metavar="PORT",
                       help=f"port of the live view (default {DEFAULT_PORT}; 0: any free port)")
    group.add_argument("--live-host", default=DEFAULT_HOST, metavar="HOST",
                       help=f"address the live view listens on (default {DEFAULT_HOST}, this machine only); any "
                            "other lets whoever reaches it watch and stop the run, and prints a warning")


def live_view_from_args(args, stream=None):
    """A :class:`testbed.live.view.LiveView` to use as a context manager for the command's
    ``--live`` options, or a context giving None without ``--live``."""
    port = getattr(args, "live_port", DEFAULT_PORT)
    host = getattr(args, "live_host", DEFAULT_HOST)
    if not getattr(args, "live", False):
        if port != DEFAULT_PORT or host != DEFAULT_HOST:
            raise ConfigurationError("--live-port and --live-host set up the live view: add --live")
        return contextlib.nullcontext(None)
    if not 0 <= port <= 65535:
        raise ConfigurationError(f"--live-port {port}: give a port from 1 to 65535 (or 0 for any free one)")
    if not host.strip():
        raise ConfigurationError("--live-host is empty: give an address such as 127.0.0.1")
    from testbed.live.server import is_loopback
    from testbed.live.view import LiveView

    stream = stream if stream is not None else sys.stderr
    if not is_loopback(host):
        print(f"warning: --live-host {host}: the live view is served beyond this machine; anyone who can reach "
              f"port {port} can watch the run and stop every robot (there is no password)", file=stream, flush=True)
    return LiveView(host, port, stream=stream)
