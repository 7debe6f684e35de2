"""The sweep's progress line."""

import io

from testbed.sweep.progress import SweepProgress, _duration


def test_progress_line_counts_and_eta():
    stream = io.StringIO()
    bar = SweepProgress(100, skipped=20, stream=stream)
    bar._t0 -= 10.0  # ten seconds in
    bar.update(done=15, failed=5, running=4, force=True)
    line = stream.getvalue().strip()
    assert "40/100: 15 done, 5 failed, 4 running, 20 skipped" in line
    assert "ETA 30s" in line  # 20 points in 10 s, 60 to go
    assert "[#########..............." in line  # 40 % of 24
    assert _duration(3725) == "1h02m" and _duration(75) == "1m15s"


def test_progress_off_writes_nothing():
    stream = io.StringIO()
    bar = SweepProgress(10, stream=stream, enabled=False)
    bar.update(done=3, force=True)
    bar.close()
    assert stream.getvalue() == ""
