"""The sweep's kernel warm-up runs a point only on hosts whose kernel cache lacks the kernels."""

from testbed import kernel_cache
from testbed.sweep import execute


class _Done:
    def __init__(self, value=None, error=None):
        self.value, self.error = value, error

    def result(self):
        if self.error is not None:
            raise self.error
        return self.value


class _Client:
    """Three workers on two hosts; host "b" has a cold cache, host "a" a warm one."""

    def __init__(self, cold_hosts, broken_hosts=()):
        self.cold, self.broken = set(cold_hosts), set(broken_hosts)
        self.points = []

    def scheduler_info(self):
        return {"workers": {"tcp://a:1": {"host": "a"}, "tcp://a:2": {"host": "a"}, "tcp://b:1": {"host": "b"}}}

    def submit(self, function, argument, workers, **_):
        host = workers[0].split("//")[1].split(":")[0]
        if function is execute.kernels_cached:
            if host in self.broken:
                return _Done(error=OSError("worker lost"))
            return _Done(host not in self.cold)
        assert function is execute.run_point and argument["overrides"]["duration"] == execute.WARM_UP_DURATION_S
        self.points.append(host)
        return _Done({"status": "ok"})

    def gather(self, futures, errors="raise"):
        return [f.result() for f in futures]


TASK = {"overrides": {}, "vision": "localiser", "base": {}, "folder": None, "figures": False}


def test_only_cold_hosts_run_a_warm_up_point():
    client = _Client(cold_hosts={"b"})
    assert execute.warm_up(client, TASK) == 1 and client.points == ["b"]
    warm = _Client(cold_hosts=())
    assert execute.warm_up(warm, TASK) == 0 and warm.points == []
    unsure = _Client(cold_hosts=(), broken_hosts={"a"})  # a host that cannot answer is warmed up
    assert execute.warm_up(unsure, TASK) == 1 and unsure.points == ["a"]


def test_kernels_cached_needs_every_part_the_point_uses(tmp_path, monkeypatch):
    monkeypatch.setitem(kernel_cache._state, "folder", str(tmp_path))
    assert execute.kernel_parts({"vision": "ideal"}) == ("loop",)
    assert execute.kernel_parts({"vision": "auto", "base": {"vision": {"mode": "ideal"}}}) == ("loop",)
    assert set(execute.kernel_parts({"vision": "auto", "base": {}})) == {"loop", "camera", "vision"}
    assert not execute.kernels_cached(("loop",))
    (tmp_path / kernel_cache.PACKAGE / "loop").mkdir(parents=True)
    (tmp_path / kernel_cache.PACKAGE / "loop" / "kernels.step-1.py311.nbi").write_text("")
    assert execute.kernels_cached(("loop",))
    assert not execute.kernels_cached(("loop", "camera", "vision"))
