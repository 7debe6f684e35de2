"""The local cluster's workers are forked from a fork server that has the thread limits in its
environment and has run the sweep's first point (kernels loaded) before the first fork; the
studies with the longest runs go first."""

import os
import pickle
from multiprocessing import forkserver

import pytest

from testbed.sweep import execute
from testbed.sweep.study import base_scenarios, make_study

dask = pytest.importorskip("dask")
pytest.importorskip("distributed")


def _quiet(text):
    pass


def _first_task(tmp_path, **fixed):
    study = make_study("paper-static", vision="ideal", fixed={"duration": 1.0, **fixed}, seeds=(3,))
    return next(execute.tasks_of(study, tmp_path, base_scenarios(study), set()))


def test_workers_start_with_one_blas_thread_and_the_first_point_loaded(tmp_path, monkeypatch):
    # Only the cluster's own settings may give the fork server its thread limits (the suite
    # sets one for every process it starts).
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    warm = execute.warm_up_task(_first_task(tmp_path))
    assert execute.run_point(warm)["status"] == "ok"  # kernels in the cache: the fork server only loads them
    with execute.dask_client(2, None, _quiet, warm_task=warm) as client:
        states = client.run(execute.worker_start_state)
        assert forkserver._forkserver._forkserver_pid is not None
    assert len(states) == 2 and len({s["pid"] for s in states.values()}) == 2
    for state in states.values():
        # NumPy's BLAS was loaded by the fork server: one thread only if the limits were in its
        # environment when it started (what the nannies set in their own environment just before
        # the fork never reaches a worker forked from it).
        assert state["blas_threads"] == 1, state
        assert state["preload"] == "ok", state  # the first point ran before the fork ...
        assert state["kernels"] > 0, state      # ... so the worker starts with its kernels
    # The fork server went with its cluster: the next one runs that cluster's own first point.
    assert forkserver._forkserver._forkserver_pid is None
    assert not execute._started_fork_server


def test_the_preload_never_raises(tmp_path, monkeypatch):
    from testbed.sweep import preload

    monkeypatch.delenv(preload.ENV, raising=False)
    assert preload._preload() == ""
    bad = tmp_path / "bad.pickle"
    bad.write_bytes(b"not a pickle")
    monkeypatch.setenv(preload.ENV, str(bad))
    assert preload._preload().startswith("UnpicklingError")
    assert preload.ENV not in os.environ  # read once: the workers forked later do not see it
    assert not bad.exists()  # and removed as it is read
    failing = execute.warm_up_task(_first_task(tmp_path))
    failing["overrides"]["controller.h"] = "not a number"
    path = tmp_path / "failing.pickle"
    path.write_bytes(pickle.dumps(failing))
    monkeypatch.setenv(preload.ENV, str(path))
    status = preload._preload()
    assert status and status != "ok"
    assert not path.exists()


INTERRUPTING_LAW = '''
import os, signal
os.kill(os.getpid(), signal.SIGINT)  # a Ctrl-C in the terminal while the fork server warms up
'''


def test_the_preload_ignores_ctrl_c_and_gives_the_workers_their_handler_back(tmp_path):
    import subprocess
    import sys

    law = tmp_path / "interrupting_law.py"
    law.write_text(INTERRUPTING_LAW)
    path = tmp_path / "task.pickle"
    path.write_bytes(pickle.dumps(execute.warm_up_task(_first_task(tmp_path, **{"controller.law": f"{law}:f"}))))
    code = ("import signal; from testbed.sweep import preload; "
            "print(preload.warm_status.split(':')[0], signal.getsignal(signal.SIGINT) is signal.default_int_handler)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, execute.PRELOAD_TASK_ENV: str(path)})
    assert done.returncode == 0 and "KeyboardInterrupt" not in done.stderr, done.stderr
    # The point's run stops (its own SIGINT handler, while it runs), quietly; the handler is back.
    assert done.stdout.split() == ["KeyboardInterrupt", "True"], done.stdout
    assert not path.exists()


def test_an_interruption_during_the_clusters_start_stops_the_fork_server(tmp_path, monkeypatch):
    real = execute._pre_spawn_environ
    calls = []

    def interrupted_the_second_time():
        calls.append(1)
        if len(calls) > 1:
            raise KeyboardInterrupt
        return real()

    monkeypatch.setattr(execute, "_pre_spawn_environ", interrupted_the_second_time)
    warm = execute.warm_up_task(_first_task(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        with execute.dask_client(2, None, _quiet, warm_task=warm):
            pass
    assert len(calls) == 2
    assert forkserver._forkserver._forkserver_pid is None and not execute._started_fork_server


def test_pre_spawn_environ_has_the_thread_limits_without_the_malloc_trim(monkeypatch):
    # Unset in this process (a nanny of an earlier cluster leaves its pre-spawn environment in
    # it), so the configuration's values are those taken.
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "EXTRA"):
        monkeypatch.delenv(name, raising=False)
    environ = execute._pre_spawn_environ()
    assert environ["OMP_NUM_THREADS"] == "1" and environ["OPENBLAS_NUM_THREADS"] == "1"
    assert "MALLOC_TRIM_THRESHOLD_" not in environ
    with dask.config.set({"distributed.nanny.pre-spawn-environ": {"OMP_NUM_THREADS": 3, "EXTRA": "x"}}):
        environ = execute._pre_spawn_environ()
    assert environ["OMP_NUM_THREADS"] == "3" and environ["EXTRA"] == "x" and environ["MKL_NUM_THREADS"] == "1"


def test_pre_spawn_environ_is_built_as_the_nanny_builds_it(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")  # the shell's value wins over the configuration
    monkeypatch.delenv("PYTHONHASHSEED", raising=False)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": {"OMP_NUM_THREADS": None, "EXTRA": 4}}):
        environ = execute._pre_spawn_environ()
    assert environ["OPENBLAS_NUM_THREADS"] == "2" and environ["EXTRA"] == "4"
    assert "OMP_NUM_THREADS" not in environ  # None unsets it, not the string 'None'
    assert environ["PYTHONHASHSEED"] == "6640"
    monkeypatch.setenv("PYTHONHASHSEED", "0")
    assert execute._pre_spawn_environ()["PYTHONHASHSEED"] == "6640"
    with dask.config.set({"distributed.nanny.pre-spawn-environ": {"PYTHONHASHSEED": 12}}):
        assert execute._pre_spawn_environ()["PYTHONHASHSEED"] == "6640"  # "0" in the shell wins, then 6640
        monkeypatch.delenv("PYTHONHASHSEED")
        assert execute._pre_spawn_environ()["PYTHONHASHSEED"] == "12"


def _hash_and_seed():
    return hash("testbed-sweep"), os.environ.get("PYTHONHASHSEED")


def test_workers_keep_the_shells_thread_limit_and_the_nannys_hash_seed(monkeypatch):
    import subprocess
    import sys

    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "PYTHONHASHSEED"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    with execute.dask_client(2, None, _quiet) as client:
        states = client.run(execute.worker_start_state)
        hashes = client.run(_hash_and_seed)
    assert [state["blas_threads"] for state in states.values()] == [2, 2], states
    expected = subprocess.run([sys.executable, "-c", "print(hash('testbed-sweep'))"], capture_output=True,
                              text=True, check=True, env={**os.environ, "PYTHONHASHSEED": "6640"}).stdout
    assert set(hashes.values()) == {(int(expected), "6640")}, hashes


def test_studies_with_the_longest_runs_go_first(tmp_path):
    studies = [make_study("paper-static", name=name, vision="ideal", fixed={"duration": duration}, seeds=(1, 2))
               for name, duration in (("short", 0.2), ("long", 0.4), ("middle", 0.3))]
    order = []
    outcome = execute.run_sweep(studies, tmp_path / "sweep", workers=0, progress=False, say=_quiet,
                                on_row=lambda row: order.append(row["study"]))
    assert outcome.done == 6
    assert order == ["long", "long", "middle", "middle", "short", "short"]
    # The summary (report.md) lists the studies in the order given, not the order they ran in.
    from testbed.sweep.summary import summarise_table

    levels = summarise_table(tmp_path / "sweep")["per_axis"]["study"]["levels"]
    assert [label for label, _, _ in levels] == ["short", "long", "middle"]


def test_a_duration_axis_counts_in_the_emulated_length():
    from testbed.sweep.axes import parse_grid

    swept = make_study("paper-static", vision="ideal", fixed={"duration": 0.3}, seeds=(1,),
                       grid=[parse_grid("duration", "0.1,0.5")])
    fixed = make_study("paper-static", vision="ideal", fixed={"duration": 0.3}, seeds=(1,))
    assert execute.emulated_length(base_scenarios(swept), swept) == 0.5
    assert execute.emulated_length(base_scenarios(fixed), fixed) == 0.3


EXITING_LAW = '''
import os
os._exit(3)  # the process ends as the law is loaded
'''


def test_a_first_point_that_ends_its_process_is_a_failed_row(tmp_path):
    from testbed.sweep.axes import parse_grid
    from testbed.sweep.table import read_results

    law = tmp_path / "exiting_law.py"
    law.write_text(EXITING_LAW)
    study = make_study("paper-static", vision="ideal", fixed={"duration": 0.2}, seeds=(1,),
                       grid=[parse_grid("controller.law", f"{law}:control,fixed-time")])
    first = next(execute.tasks_of(study, tmp_path, base_scenarios(study), set()))
    assert execute.names_user_code(first)  # so the fork server does not run it
    assert not execute.names_user_code(_first_task(tmp_path))  # a shipped scenario and law: it does
    outcome = execute.run_sweep(study, tmp_path / "sweep", workers=2, progress=False, say=_quiet)
    rows = read_results(tmp_path / "sweep")
    status = dict(zip(rows["controller.law"].to_pylist(), rows["status"].to_pylist()))
    assert status == {f"{law}:control": "error", "fixed-time": "ok"}, status
    assert (outcome.done, outcome.failed) == (1, 1)
    assert forkserver._forkserver._forkserver_pid is None


def test_a_cluster_whose_warm_up_ends_the_fork_server_starts_without_it(tmp_path):
    law = tmp_path / "exiting_law.py"
    law.write_text(EXITING_LAW)
    warm = execute.warm_up_task(_first_task(tmp_path, **{"controller.law": f"{law}:control"}))
    with execute.dask_client(2, None, _quiet, warm_task=warm) as client:
        states = client.run(execute.worker_start_state)
    assert len(states) == 2
    assert all(state["preload"] == "" for state in states.values()), states  # no warm-up the second time
    assert not execute._started_fork_server and forkserver._forkserver._forkserver_pid is None


def test_a_fork_server_that_died_is_replaced_not_reused(monkeypatch):
    server = forkserver._forkserver
    assert execute.start_fork_server(execute._pre_spawn_environ())
    first = server._forkserver_pid

    def failing_stop():
        raise OSError("stopping failed")

    monkeypatch.setattr(server, "_stop", failing_stop)
    execute.stop_fork_server()  # killed, but not reaped nor forgotten by multiprocessing
    monkeypatch.undo()
    try:
        assert execute.start_fork_server(execute._pre_spawn_environ())  # a new one, not the dead one
        assert server._forkserver_pid not in (None, first)
    finally:
        execute.stop_fork_server()
    assert server._forkserver_pid is None


def test_no_kernel_cache_folder_is_not_a_warm_cache(monkeypatch):
    from testbed import kernel_cache

    monkeypatch.setitem(kernel_cache._state, "folder", None)
    assert not execute.kernels_cached(("loop",))


def test_the_fork_server_is_single_threaded_after_a_localiser_point(tmp_path):
    import subprocess
    import sys

    study = make_study("paper-static", vision="localiser", fixed={"duration": 1.0}, seeds=(3,))
    path = tmp_path / "task.pickle"
    path.write_bytes(pickle.dumps(execute.warm_up_task(next(execute.tasks_of(study, tmp_path, base_scenarios(study),
                                                                              set())))))
    code = ("import os; from testbed.sweep import preload; "
            "print(preload.warm_status, len(os.listdir(f'/proc/{os.getpid()}/task')))")
    limits = {name: "1" for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env={**os.environ, **limits, execute.PRELOAD_TASK_ENV: str(path)})
    # OpenCV's pool (started by the localiser's filters) is gone: only the thread that forks.
    assert done.stdout.split() == ["ok", "1"], (done.stdout, done.stderr[-2000:])
