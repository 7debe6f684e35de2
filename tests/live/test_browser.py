"""The live view in a real browser: a run on the wall clock with ``--live``, its page in headless
Chromium; the image updates, markers and errors are drawn, and the stop button stops every robot.

One run and one browser for the module; the stop test is last (it ends the run).
"""

from __future__ import annotations

import json
import signal

import numpy as np
import pytest

from tests.live.conftest import spawn_live, wait_for

CANVAS_SUM = """
const c = document.getElementById(arguments[0]);
const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
let s = 0;
for (let i = 0; i < d.length; i += 97) s = (s * 31 + d[i]) % 1000000007;
return s;
"""

#: Colours (RGBA) of the overlay at the vertices of the lower half of each seen marker's outline
#: (the labels sit over the upper half), each marker drawn alone (robots side by side would cover
#: each other's outlines with their labels), and the lost markers counted by the last drawing.
OUTLINE_PIXELS = """
const g = document.getElementById('overlay').getContext('2d');
const lost = arguments[0];
let counted = 0;
const pixels = window.liveView.lastMarkers.filter(m => m.known && m.seen).map(m => {
  const alone = Object.assign({}, m, lost ? {seen: false, lost: true} : {});
  counted += window.liveView.draw({index: -1, markers: [alone]}).lost;
  return m.outline.slice(9, 16).map(p => Array.from(g.getImageData(Math.round(p[0]), Math.round(p[1]), 1, 1).data));
});
return [pixels, counted];
"""

#: How many pixels of the error chart have a colour close to the given one.
COLOUR_COUNT = """
const c = document.getElementById(arguments[0]);
const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
const [r, g, b] = arguments[1];
let n = 0;
for (let i = 0; i < d.length; i += 4)
  if (Math.abs(d[i] - r) < 40 && Math.abs(d[i + 1] - g) < 40 && Math.abs(d[i + 2] - b) < 40) n++;
return n;
"""


@pytest.fixture(scope="module")
def live_page(browser, tmp_path_factory):
    folder = tmp_path_factory.mktemp("live") / "run"
    process, url = spawn_live(["emulate", "paper-static", "--realtime", "--duration", "40"], folder)
    try:
        browser.get(url)
        wait_for(lambda: browser.execute_script("return window.liveView.framesDrawn") >= 2, limit=90)  # a kernel compile
        yield browser, process, folder
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            process.wait(timeout=20)


def test_the_camera_image_updates(live_page):
    browser, _, _ = live_page
    first = browser.execute_script("return window.liveView.lastFrame")
    before = browser.execute_script(CANVAS_SUM, "camera")
    later = wait_for(lambda: (lambda f: f if f > first + 5 else 0)(
        browser.execute_script("return window.liveView.lastFrame")))
    assert later > first
    # a new picture, not the same one again (robots standing still before their first command
    # can give the same pixels for a while)
    wait_for(lambda: browser.execute_script(CANVAS_SUM, "camera") != before)


def test_every_marker_is_outlined_with_its_id_and_the_errors_are_charted(live_page):
    browser, _, _ = live_page
    assert browser.execute_script("return window.liveView.markersDrawn") == 4
    markers = browser.execute_script("return window.liveView.lastMarkers")
    assert sorted(m["marker"] for m in markers) == [1, 2, 3, 4]
    pixels, _ = browser.execute_script(OUTLINE_PIXELS, False)
    assert len(pixels) == 4
    for vertices in pixels:
        green = [p for p in vertices if p[3] > 200 and p[1] > 150 and p[0] < 120]
        assert len(green) >= 6, vertices  # the outline is drawn in the 'seen' colour round the marker
    wait_for(lambda: int(browser.execute_script("return document.body.dataset.errorPoints || 0")) > 10)
    # the worst pairwise error's curve (it grows as the run goes: a busy machine draws fewer points)
    wait_for(lambda: browser.execute_script(COLOUR_COUNT, "errors", [0, 0, 0]) > 50)
    assert browser.execute_script(COLOUR_COUNT, "errors", [0xc6, 0x28, 0x28]) > 20  # the eq. 10 bound's line
    worst_text = browser.find_element("id", "worst-now").text
    assert float(worst_text) > 0
    table = browser.find_element("id", "robots").text
    assert "connected" in table and "yes" in table


def test_a_lost_marker_is_flagged_in_red(live_page):
    browser, _, _ = live_page
    pixels, lost = browser.execute_script(OUTLINE_PIXELS, True)
    assert len(pixels) == 4 and lost == 4
    for vertices in pixels:
        red = [p for p in vertices if p[3] > 200 and p[0] > 200 and p[1] < 90 and p[2] < 120]  # the 'lost' colour
        assert len(red) >= 6, vertices


def test_the_stop_button_stops_every_robot_as_ctrl_c_does(live_page):
    browser, process, folder = live_page
    browser.find_element("id", "stop").click()
    ending = wait_for(lambda: browser.execute_script("return document.body.dataset.ending"), limit=20)
    assert ending.startswith("stopped from the live view")
    assert process.wait(timeout=20) == 130  # Ctrl-C's exit status
    assert "stopped from the live view" in process.stderr.read()
    report = json.loads((folder / "report.json").read_text())
    assert report["ending"].startswith("stopped from the live view at ")
    detections = np.loadtxt(folder / "detections.csv", delimiter=",", skiprows=1)
    assert detections[-1, 1] < 39  # the loop ended before the scenario's 40 s (a loop running behind counts too)
    assert report["robots_moving_after_stop"] == 0   # the emulated firmware's wheel speeds, all zero
    assert report["stops_acknowledged"] == 4
    commands = np.loadtxt(folder / "commands.csv", delimiter=",", skiprows=1)
    assert np.any(commands[-4:, 9:11] != 0)  # they were driving when the button was pressed
    assert "stopped from the live view" in (folder / "report.md").read_text()
