"""Live view in the browser while a run goes: camera with detections, formation errors, delays and
link states as they happen, and one stop button.

* :mod:`testbed.live.view`: :class:`LiveView`, the observer the session hands to the loop
  (``frame`` after every control step, ``commands`` for every block of command rows). The loop's
  thread only copies a few small arrays per frame (and one image a few times a second); a worker
  thread computes the errors, draws nothing (the page draws the overlays) and encodes the JPEGs.
* :mod:`testbed.live.server`: the standard library's HTTP server on 127.0.0.1, one page, a
  Server-Sent Events stream, the newest JPEG frames and the only mutating endpoint, ``POST /stop``,
  which ends the run through the same path as Ctrl-C (:meth:`testbed.live.view.LiveView.request_stop`).
* :mod:`testbed.live.options`: ``--live``, ``--live-port`` and ``--live-host`` for the commands.
* ``static/``: the page (plain HTML, CSS and JavaScript; charts drawn on canvases by hand), so
  nothing is fetched from the network at run time.
"""
