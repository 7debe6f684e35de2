"""The results table: report flattening, merging rows whose columns differ, resume set."""

import math

from testbed.sweep.table import ResultsTable, flatten_report, read_results


def test_flatten_report_keeps_every_scalar():
    report = {"settling_time_s": float("nan"), "reached": False, "loop_delay_s": {"mean": 0.6, "p95": 0.7},
              "robots": [{"robot": 1, "inherent_delay_s": {"max": 0.15}}, {"robot": 2, "inherent_delay_s": {"max": 0.2}}],
              "overlapped_stages": ["render"], "scenario": "x"}
    flat = flatten_report(report)
    assert math.isnan(flat["settling_time_s"]) and flat["reached"] is False
    assert flat["loop_delay_s.p95"] == 0.7
    assert flat["robots.2.inherent_delay_s.max"] == 0.2
    assert "overlapped_stages" not in flat and flat["scenario"] == "x"


def test_rows_with_different_columns_merge_and_resume_set(tmp_path):
    table = ResultsTable(tmp_path, flush_rows=1)
    table.add({"point_id": "a", "status": "ok", "source_hash": "h1", "x": 1, "bound": 34.5})
    table.add({"point_id": "b", "status": "error", "source_hash": "h1", "x": 2.5, "error": "boom"})
    table.add({"point_id": "c", "status": "ok", "source_hash": "h0", "x": "text"})
    assert len(list((tmp_path / "parts").glob("part-*.parquet"))) == 3
    assert table.done("h1") == {"a"}  # failed points and other sources run again
    table.add({"point_id": "b", "status": "ok", "source_hash": "h1", "x": 2.5})
    assert table.consolidate() == 3  # b's later success replaces its failure
    assert not list((tmp_path / "parts").glob("*.parquet"))
    merged = read_results(tmp_path)
    rows = {r["point_id"]: r for r in merged.to_pylist()}
    assert rows["b"]["status"] == "ok" and rows["a"]["bound"] == 34.5 and rows["b"]["bound"] is None
    assert rows["c"]["x"] == "text" and rows["a"]["x"] == "1"  # a column of mixed kinds becomes text
    assert table.done("h1") == {"a", "b"}
    csv = (tmp_path / "results.csv").read_text().splitlines()
    assert len(csv) == 4 and "point_id" in csv[0]


def test_cluster_map_in_process_retries_once_and_reports_each_error():
    from testbed.sweep.execute import cluster_map

    calls = []

    def flaky(item):
        calls.append(item)
        if item == "always":
            raise ValueError(f"bad {calls.count(item)}")
        if item == "once" and calls.count(item) == 1:
            raise RuntimeError("lost")
        return {"value": item}

    with cluster_map(flaky, ["ok", "once", "always"], workers=0) as results:
        out = {item: (result, attempts) for item, result, attempts in results}
    assert out["ok"] == ({"value": "ok"}, 1)
    assert out["once"] == ({"value": "once"}, 2)
    result, attempts = out["always"]
    assert attempts == 2 and result["status"] == "error"
    assert result["error"] == "attempt 1: ValueError: bad 1; attempt 2: ValueError: bad 2"
