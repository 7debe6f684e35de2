"""The README's picture of the live view: a run with ``--live`` on the wall clock, its page in
headless Chromium, a screenshot at a given run time, then the stop button.

    PYTHONPATH=$PWD python3 scripts/live_screenshot.py                     # docs/figures/live-view.png
    PYTHONPATH=$PWD python3 scripts/live_screenshot.py --scenario paper-static --at 12 --out /tmp/view.png

Needs Chromium and its driver (Debian: ``apt-get install chromium chromium-driver``) and selenium
(the test extra).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="paper-static-faults")
    parser.add_argument("--at", type=float, default=22.0, help="run time of the screenshot (s)")
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures" / "live-view.png"))
    parser.add_argument("--size", default="1500,940", help="browser window, px")
    args = parser.parse_args()

    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    folder = Path(tempfile.mkdtemp(prefix="live-shot-")) / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    run = subprocess.Popen([sys.executable, "-m", "testbed", "emulate", args.scenario, "--realtime", "--live",
                            "--live-port", "0", "--out", str(folder), "--no-figures",
                            "--duration", str(args.at + 10)], env=env, stderr=subprocess.PIPE, text=True)
    url = re.search(r"http://\S+", run.stderr.readline()).group(0)
    options = Options()
    options.binary_location = shutil.which("chromium") or shutil.which("chromium-browser")
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", f"--window-size={args.size}",
                 "--hide-scrollbars"):
        options.add_argument(flag)
    browser = webdriver.Chrome(options=options, service=Service(shutil.which("chromedriver")))
    try:
        browser.get(url)
        while True:
            t = browser.execute_script("return window.liveView.state ? window.liveView.state.t : 0")
            if t >= args.at or run.poll() is not None:
                break
            time.sleep(0.1)
        time.sleep(0.3)  # the newest frame drawn
        browser.save_screenshot(args.out)
        print(f"wrote {args.out} at run time {t:.1f} s")
        browser.find_element("id", "stop").click()
        run.wait(timeout=30)
        print(f"run ended with status {run.returncode}: {run.stderr.read().strip().splitlines()[-1]}")
    finally:
        browser.quit()
        if run.poll() is None:
            run.kill()


if __name__ == "__main__":
    main()
