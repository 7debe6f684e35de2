"""A run with ``--live`` in a subprocess, and headless Chromium (Debian's ``chromium`` and
``chromium-driver``, installed by ``.ci/run``) driven by selenium."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = ("chromium", "chromium-browser", "google-chrome")


def spawn_live(args: list[str], folder: Path) -> tuple[subprocess.Popen, str]:
    """Start ``testbed ARGS --live --live-port 0 --out FOLDER`` and return it with the page's address."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    process = subprocess.Popen([sys.executable, "-m", "testbed", *args, "--live", "--live-port", "0",
                                "--out", str(folder), "--no-figures"],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    line = process.stderr.readline()
    found = re.search(r"live view: (http://127\.0\.0\.1:\d+/)", line)
    if found is None:
        process.kill()
        raise AssertionError(f"no live view address printed: {line}{process.stderr.read()}")
    return process, found.group(1)


def _find(names) -> str | None:
    for name in names:
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    binary, driver = _find(CHROMIUM), _find(("chromedriver",))
    if binary is None or driver is None:
        pytest.fail("headless Chromium not found: install Debian's chromium and chromium-driver (.ci/run does)")
    options = Options()
    options.binary_location = binary
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1600,1000",
                 "--disable-dev-shm-usage"):
        options.add_argument(flag)
    session = webdriver.Chrome(options=options, service=Service(driver))
    try:
        yield session
    finally:
        session.quit()


def wait_for(condition, limit: float = 15.0, step: float = 0.1):
    """Poll ``condition()`` until it returns something true; that value, or AssertionError."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(step)
    raise AssertionError("condition not met in time")


def read_events(port: int, on_event, stop) -> None:
    """A page without a browser: reads ``/events`` and calls ``on_event(name, data)`` for each
    message until ``stop`` (a threading.Event) is set or the stream ends."""
    import http.client
    import json

    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        connection.request("GET", "/events")
        response = connection.getresponse()
        event = None
        while not stop.is_set():
            line = response.fp.readline().decode()
            if not line:
                return
            if line.startswith("event: "):
                event = line[7:].strip()
            elif line.startswith("data: "):
                on_event(event, json.loads(line[6:]))
    except OSError:
        return
    finally:
        connection.close()


def post_stop(port: int) -> int:
    import http.client

    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        connection.request("POST", "/stop", headers={"X-Live-Stop": "1"})
        return connection.getresponse().status
    finally:
        connection.close()
