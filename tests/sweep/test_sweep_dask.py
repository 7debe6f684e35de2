"""A small sweep end to end on Dask: two worker processes, short ideal-vision points, a point
with a bad parameter combination, a point whose worker dies once, an interruption and a resume,
and the command line with its own local cluster."""

import logging

import pytest

from testbed.cli import main
from testbed.sweep.axes import parse_grid
from testbed.sweep.execute import run_sweep
from testbed.sweep.study import make_study
from testbed.sweep.summary import write_summary
from testbed.sweep.table import read_results

dask = pytest.importorskip("dask")
distributed = pytest.importorskip("distributed")

# The first import of this controller anywhere kills its process (a worker that dies mid-point);
# every later import gives a controller that keeps the robots still.
KILLER = '''
import os
FLAG = os.path.join(os.path.dirname(__file__), "died-once")
try:
    os.close(os.open(FLAG, os.O_CREAT | os.O_EXCL))
    os._exit(3)
except FileExistsError:
    pass
import numpy as np
def stay(t, poses):
    return np.zeros((len(poses), 2))
'''


@pytest.fixture(scope="module")
def scheduler():
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                           dashboard_address=None, silence_logs=logging.CRITICAL)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def _quiet(text):
    pass


def test_failures_are_rows_and_are_retried_once(scheduler, tmp_path):
    killer = tmp_path / "killer.py"
    killer.write_text(KILLER)
    study = make_study("paper-static", vision="ideal", fixed={"duration": 1.0}, seeds=(1,), grid=[
        parse_grid("controller.law", f"fixed-time,{killer}:stay"), parse_grid("controller.m", "19,21")])
    outcome = run_sweep(study, tmp_path / "sweep", scheduler=scheduler, progress=False, say=_quiet)
    assert (outcome.done, outcome.failed) == (2, 2)
    rows = {(r["controller.law"], r["controller.m"]): r for r in read_results(tmp_path / "sweep").to_pylist()}
    assert len(rows) == 4
    for law in ("fixed-time", f"{killer}:stay"):
        bad = rows[(law, 21)]
        assert bad["status"] == "error" and "must be less than controller.n" in bad["error"]
        assert bad["attempts"] == 2  # retried once, then recorded
    died = rows[(f"{killer}:stay", 19)]
    assert died["status"] == "ok" and died["attempts"] == 2  # its first worker died; the retry ran it
    assert (tmp_path / "died-once").exists()
    good = rows[("fixed-time", 19)]
    assert good["status"] == "ok" and good["duration_s"] == 1.0 and good["worker"].startswith("tcp://127.0.0.1")
    assert good["source_hash"] and good["version"] and good["point_wall_s"] > 0
    assert "loop_delay_s.p95" in good and "robots.4.inherent_delay_s.max" in good


def test_interrupted_sweep_resumes_without_redoing_points(scheduler, tmp_path):
    study = make_study("paper-static", vision="ideal", fixed={"duration": 1.0}, seeds=(1, 2, 3, 4, 5),
                       grid=[parse_grid("controller.h", "0.4")])
    first = []

    def interrupt_after_two(row):
        first.append(row["point_id"])
        if len(first) == 2:
            raise KeyboardInterrupt

    folder = tmp_path / "sweep"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(study, folder, scheduler=scheduler, progress=False, on_row=interrupt_after_two, say=_quiet,
                  flush_s=0.0)
    kept = read_results(folder).column("point_id").to_pylist()
    assert set(first) <= set(kept) and 2 <= len(kept) < 5

    second = []
    outcome = run_sweep(study, folder, scheduler=scheduler, progress=False, on_row=lambda r: second.append(r["point_id"]),
                        say=_quiet)
    assert outcome.skipped == len(kept) and outcome.done == 5 - len(kept)
    assert not set(second) & set(kept)
    table = read_results(folder, dedupe=False)
    assert table.num_rows == 5 and sorted(table.column("seed").to_pylist()) == [1, 2, 3, 4, 5]
    paths = write_summary(folder)
    assert "| points in the table | 5 (ran: 5, failed: 0) |" in paths[0].read_text()
    assert all(p.stat().st_size > 0 for p in paths)


def test_command_line_sweep_on_its_own_local_cluster(tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["sweep", "paper-static", "--vision", "ideal", "--duration", "1", "--grid", "controller.h=0.3,0.5",
            "--workers", "2", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "local cluster: 2 worker processes" in text and "2 points done, 0 failed" in text
    assert len((out / "results.csv").read_text().splitlines()) == 3
    assert (out / "report.md").is_file() and (out / "summary_settling.png").is_file()
    assert main(args + ["--workers", "0"]) == 0  # in-process, and nothing left to run
    assert "0 points done, 0 failed, 2 already in the table" in capsys.readouterr().out
