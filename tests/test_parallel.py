"""testbed.parallel: results in job order, retries after crashes and errors, failure reports."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

from testbed.errors import UserError
from testbed.parallel import Backend, Job, run_jobs


def square(x: int) -> int:
    return x * x


def pid_and_threads(_: int) -> tuple[int, str]:
    return os.getpid(), os.environ.get("OMP_NUM_THREADS", "")


def raise_value_error(x: int) -> int:
    raise ValueError(f"bad value {x}")


def raise_user_error(x: int) -> int:
    raise UserError(f"scene {x}: width must be > 0")


def die_first_time(marker: str, value: int) -> int:
    """Kill this worker the first time it is called for ``marker``; return ``value`` afterwards."""
    path = Path(marker)
    if not path.exists():
        path.write_text("died once")
        os.kill(os.getpid(), signal.SIGKILL)
    return value


def always_die(_: int) -> int:
    os.kill(os.getpid(), signal.SIGKILL)


def sleep_then(seconds: float, value: int) -> int:
    import time

    time.sleep(seconds)
    return value


def flaky(marker: str) -> str:
    """Raise on the first call, succeed on the second (a transient error)."""
    path = Path(marker)
    if not path.exists():
        path.write_text("x")
        raise OSError("transient")
    return "ok"


@pytest.mark.parametrize("backend", ["serial", "local"])
def test_results_in_job_order(backend):
    jobs = [Job(f"j{i}", square, (i,)) for i in range(7)]
    seen = []
    report = run_jobs(jobs, on_result=lambda k, v: seen.append(k), backend=Backend(backend, workers=2))
    assert list(report.results) == [f"j{i}" for i in range(7)]
    assert list(report.results.values()) == [i * i for i in range(7)]
    assert sorted(seen) == sorted(report.results) and not report.failures


def test_local_workers_are_separate_single_threaded_processes():
    report = run_jobs([Job(str(i), pid_and_threads, (i,)) for i in range(6)], backend=Backend("local", workers=2))
    pids = {pid for pid, _ in report.results.values()}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert {threads for _, threads in report.results.values()} == {"1"}


def test_killed_worker_is_replaced_and_its_job_retried(tmp_path):
    jobs = [Job("a", square, (3,)), Job("dies", die_first_time, (str(tmp_path / "m"), 42)), Job("b", square, (4,))]
    report = run_jobs(jobs, backend=Backend("local", workers=2, retries=1))
    assert report.results == {"a": 9, "dies": 42, "b": 16}
    assert report.retried == {"dies": 2} and not report.failures


def test_job_that_always_crashes_is_reported_and_the_rest_finish():
    jobs = [Job(f"ok{i}", square, (i,)) for i in range(4)] + [Job("doomed", always_die, (0,))]
    report = run_jobs(jobs, backend=Backend("local", workers=2, retries=2))
    assert report.results == {f"ok{i}": i * i for i in range(4)}
    [failure] = report.failures
    assert failure.key == "doomed" and failure.attempts == 3 and "SIGKILL" in failure.error
    with pytest.raises(UserError, match="1 job\\(s\\) failed"):
        report.raise_for_failures("test")
    assert "FAILED doomed after 3 attempt(s)" in report.summary()


@pytest.mark.parametrize("backend", ["serial", "local"])
def test_exceptions_are_retried_but_user_errors_are_not(tmp_path, backend):
    jobs = [Job("flaky", flaky, (str(tmp_path / "f"),)), Job("value", raise_value_error, (1,)),
            Job("user", raise_user_error, (2,))]
    report = run_jobs(jobs, backend=Backend(backend, workers=2, retries=2))
    assert report.results == {"flaky": "ok"}
    failures = {f.key: f for f in report.failures}
    assert failures["value"].attempts == 3 and "ValueError: bad value 1" in failures["value"].error
    assert failures["user"].attempts == 1 and "width must be > 0" in failures["user"].error


def test_bad_arguments_are_user_errors():
    with pytest.raises(UserError, match="backend must be one of"):
        run_jobs([], backend="spark")
    with pytest.raises(UserError, match="unique"):
        run_jobs([Job("a", square, (1,)), Job("a", square, (2,))])
    with pytest.raises(UserError, match="workers must be >= 1"):
        run_jobs([], backend=Backend("local", workers=0))
    with pytest.raises(UserError, match="--address is for --backend ray"):
        run_jobs([], backend=Backend("local", address="auto"))


def test_ray_backend_matches_local(tmp_path):
    pytest.importorskip("ray")
    jobs = [Job(f"j{i}", square, (i,)) for i in range(5)]
    jobs += [Job("value", raise_value_error, (1,)), Job("dies", die_first_time, (str(tmp_path / "m"), 7))]
    import sys

    from ray import cloudpickle  # Ray workers cannot import this test module by name: ship it by value

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    report = run_jobs(jobs, backend=Backend("ray", workers=2, retries=1))
    assert report.results == {**{f"j{i}": i * i for i in range(5)}, "dies": 7}
    assert [f.key for f in report.failures] == ["value"] and report.failures[0].attempts == 2


def test_worker_that_cannot_start_is_a_clear_error(tmp_path):
    """A script without a __main__ guard re-runs itself in every worker; say so instead of retrying."""
    script = tmp_path / "unguarded.py"
    script.write_text("import sys\nsys.path[:0] = %r\nfrom testbed.parallel import Backend, Job, run_jobs\n"
                      "from test_parallel import square\n"
                      "print(run_jobs([Job('a', square, (2,))], backend=Backend('local', workers=1)).results)\n" % (sys.path,))
    import subprocess

    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "failed to start" in out.stderr and "__main__" in out.stderr


def test_report_counts_the_workers_started():
    report = run_jobs([Job("only", square, (3,))], backend=Backend("local", workers=2))
    assert report.workers == 1 and report.results == {"only": 9}


def test_ray_backend_without_ray_is_a_clear_error(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    with pytest.raises(UserError, match="needs Ray: pip install ray"):
        run_jobs([Job("a", square, (1,))], backend="ray")


@pytest.mark.parametrize("backend", ["local", "ray"])
def test_a_job_past_its_timeout_is_stopped_and_reported(backend):
    if backend == "ray":
        pytest.importorskip("ray")
        from ray import cloudpickle

        cloudpickle.register_pickle_by_value(sys.modules[__name__])
    jobs = [Job("quick", square, (5,)), Job("hangs", sleep_then, (600.0, 1)), Job("also quick", square, (6,))]
    report = run_jobs(jobs, backend=Backend(backend, workers=2, retries=1, timeout_s=2.0))
    assert report.results == {"quick": 25, "also quick": 36}
    [failure] = report.failures
    assert failure.key == "hangs" and failure.attempts == 2 and "timed out after 2 s" in failure.error


def test_timeout_needs_workers():
    with pytest.raises(UserError, match="not serial"):
        run_jobs([Job("a", square, (1,))], backend=Backend("serial", timeout_s=1.0))
    with pytest.raises(UserError, match="must be > 0"):
        run_jobs([Job("a", square, (1,))], backend=Backend("local", timeout_s=0.0))


def test_ray_worker_with_other_library_versions_is_refused(monkeypatch):
    pytest.importorskip("ray")
    import testbed.parallel as parallel
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    real = parallel.runtime_identity()
    monkeypatch.setattr(parallel, "runtime_identity", lambda: {**real, "numpy": "0.0.1"})  # the driver only
    report = run_jobs([Job("a", square, (2,))], backend=Backend("ray", workers=1, retries=2))
    [failure] = report.failures
    assert failure.attempts == 1 and "numpy" in failure.error and "0.0.1 here" in failure.error
