"""apc_sweep on Dask: the same map in one thread, on a local cluster and on an external cluster
(real ``dask scheduler`` / ``dask worker`` processes on 127.0.0.1), and a worker killed with
SIGKILL in the middle of a point's search costs only the trial it was running: another worker
takes the point from the trials the dead one had sent."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest
from ros_process import NodeProcess, console_script
from sweep_helpers import essence, tiny, trial_lines, trial_verdicts, wait_for

from apc_controller import sweep
from apc_controller.sweep import EngineConfig, Progress, run_sweep


class DaskCluster:
    """``dask scheduler`` + ``dask worker`` processes on 127.0.0.1 (no nanny: a killed worker
    stays dead), with a client to watch the scheduler."""

    def __init__(self, env: dict[str, str], log_dir: Path, workers: int) -> None:
        from distributed import Client

        dask = console_script("dask")
        scheduler_file = log_dir / "scheduler.json"
        self.processes: dict[str, NodeProcess] = {}
        self.scheduler = NodeProcess(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(scheduler_file)],
            env, log_dir, "scheduler",
        )  # fmt: skip
        try:
            wait_for(lambda: scheduler_file.exists() and scheduler_file.stat().st_size > 0,
                     30, "the scheduler file")  # fmt: skip
            self.address = json.loads(scheduler_file.read_text())["address"]
            for i in range(workers):
                name = f"w{i}"
                self.processes[name] = NodeProcess(
                    [dask, "worker", self.address, "--host", "127.0.0.1", "--nthreads", "1",
                     "--no-nanny", "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                     "--name", name],
                    env, log_dir, name,
                )  # fmt: skip
            self.client = Client(self.address, timeout=30, set_as_default=False)
            self.client.wait_for_workers(workers, timeout=60)
        except BaseException:
            self.close()
            raise

    def names(self) -> dict[str, str]:
        """Worker address -> name."""
        return {a: w["name"] for a, w in self.client.scheduler_info()["workers"].items()}

    def listening(self) -> list[str]:
        """The ``ss -ltnp`` lines of the cluster's processes (empty without ss)."""
        if shutil.which("ss") is None:
            return []
        pids = [self.scheduler.proc.pid, *(p.proc.pid for p in self.processes.values())]
        out = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout
        return [line for line in out.splitlines() if any(f"pid={pid}," in line for pid in pids)]

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        for proc in self.processes.values():
            proc.stop(signal.SIGTERM)
        self.scheduler.stop(signal.SIGTERM)


@pytest.fixture
def loopback_env(ros_env: dict[str, str]) -> dict[str, str]:
    return dict(ros_env, MPLBACKEND="Agg")


@pytest.fixture(scope="module")
def reference() -> dict[str, Any]:
    """The tiny map in one worker thread of this process (no subprocess)."""
    return run_sweep(tiny(), EngineConfig(workers=0), progress=Progress(mode="off"))


def test_same_results_in_one_thread_a_local_cluster_and_an_external_one(
    reference, tmp_path, loopback_env
):
    local = run_sweep(tiny(), EngineConfig(workers=2), tmp_path / "local",
                      progress=Progress(mode="off"))  # fmt: skip
    cluster = DaskCluster(loopback_env, tmp_path / "cluster", workers=2)
    try:
        external = run_sweep(
            tiny(), EngineConfig(scheduler=cluster.address), tmp_path / "external",
            progress=Progress(mode="off"),
        )  # fmt: skip
        addresses = set(cluster.names())
        listening = cluster.listening()
    finally:
        cluster.close()
    assert essence(local) == essence(reference) == essence(external)
    assert local["trials"] == reference["trials"] == external["trials"] > 8
    # every trial, not only the reported pairs, is the same and is in the trial file
    assert trial_verdicts(tmp_path / "local") == trial_verdicts(tmp_path / "external")
    assert len(trial_lines(tmp_path / "external")) == external["trials"]
    ran_on = {r["worker"] for r in trial_lines(tmp_path / "external")}
    assert ran_on <= addresses
    assert "local cluster of 2" in local["engine"] and cluster.address in external["engine"]
    # scheduler, its HTTP server and the workers listen on loopback only
    assert all(line.split()[3].startswith("127.0.0.1:") for line in listening), listening


def test_a_killed_worker_costs_only_its_running_trials(tmp_path, loopback_env):
    directions = sweep.direction_angles(3)
    expected = run_sweep(tiny(directions), EngineConfig(workers=0), progress=Progress(mode="off"))
    cluster = DaskCluster(loopback_env, tmp_path / "cluster", workers=2)
    out = tmp_path / "sweep"
    try:
        run = NodeProcess(
            [console_script("apc_sweep"), "--scheduler", cluster.address, "--output", str(out),
             "--controllers", "id,orthogonal", "--phases", "start", "--directions", "3",
             "--resolution", "2", "--recovery-time", "0.5", "--progress", "lines"],
            loopback_env, tmp_path, "apc_sweep",
        )  # fmt: skip
        with run:
            names = cluster.names()

            def busy_worker() -> tuple[str, set[str]] | None:
                """A worker in the middle of a point: its running point has sent a trial."""
                sent = {r["task"] for r in trial_lines(out)}
                for address, keys in cluster.client.processing().items():
                    if set(keys) & sent:
                        return address, set(keys)
                return None

            victim, _ = wait_for(busy_worker, 60, "a worker in the middle of a point")
            proc = cluster.processes[names[victim]]
            os.kill(proc.proc.pid, signal.SIGSTOP)  # frozen: it can finish nothing from now on
            # (Not "wait for two trials elsewhere" first: near the end of a fast map the other
            # worker may have fewer than two left, and the wait then measured the machine.)
            running = set(cluster.client.processing()[victim])
            before = trial_lines(out)
            os.kill(proc.proc.pid, signal.SIGKILL)
            wait_for(lambda: not run.alive(), 120, "the sweep to finish")
            assert run.proc.returncode == 0, run.output()
        after = trial_lines(out)
    finally:
        cluster.close()
    doc = json.loads((out / "sweep.json").read_text())
    assert essence(doc) == essence(expected)
    assert running, "the frozen worker had a point assigned"
    # nothing lost, nothing run twice, nothing that had finished run again
    assert len(after) == expected["trials"] == doc["trials"]
    assert len({(r["controller"], r["direction"], r["index"]) for r in after}) == len(after)
    assert after[: len(before)] == before
    # the victim's points went on on the other worker from where the victim was: the trials
    # it had sent were kept (above), the rest ran there. (A trial the victim sent just before
    # it froze can reach the file after `before` was read: at most one per running point.)
    survivor = next(a for a in names if a != victim)
    late = [r for r in after[len(before):] if r["worker"] != survivor]
    assert all(r["worker"] == victim and r["task"] in running for r in late), late
    assert len(late) <= len(running), late
    midway = [key for key in running if any(r["task"] == key for r in before)]
    assert midway, f"none of the victim's points {running} had sent a trial"
    for key in midway:
        workers = [r["worker"] for r in after if r["task"] == key]  # in the order they ended
        assert workers[0] == victim and workers[-1] == survivor, (key, workers)
        assert workers == sorted(workers, key=lambda w: w == survivor), (key, workers)


def test_bad_scheduler_addresses_are_one_line_errors(tmp_path, capsys):
    out = str(tmp_path / "out")
    for args in (["--scheduler", "localhost"], ["--scheduler", "tcp://127.0.0.1:99999"],
                 ["--scheduler", "tcp://127.0.0.1:1", "--connect-timeout", "1"]):  # fmt: skip
        assert sweep.main([*args, "--quick", "--output", out, "--progress", "off"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("[apc_sweep] error:") and "\n" not in err, err
        assert "Traceback" not in err


def test_a_ctrl_c_while_a_result_is_fetched_is_raised_once_the_call_returns(caplog):
    """Ctrl-C inside distributed's blocking ``sync()`` can make it log a NameError traceback
    (its cancel callback, distributed 2026.11.0); the engine holds the signal for that call."""
    from apc_controller.sweep.engine import Engine

    # Ctrl-C as a terminal gives it: a suite started in the background by a non-interactive
    # shell inherits SIGINT ignored, and a held signal then ends in the handler it had (the
    # fresh-clone runs of ff122f1 and a9e49cd, started with `&`: DID NOT RAISE).
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _ctrl_c_during_a_fetch(Engine)
    finally:
        signal.signal(signal.SIGINT, before)
    assert "Traceback" not in caplog.text


def _ctrl_c_during_a_fetch(engine_class: type) -> None:
    import threading
    import time

    with engine_class(EngineConfig(workers=0)) as engine:
        future = engine.client.submit(time.sleep, 2.0, pure=False)
        fetch = future.result
        sent = threading.Event()

        def fetch_interrupted(*args: object, **kwargs: object) -> object:
            # Inside the engine's call: the Ctrl-C lands while distributed waits for the task
            # (2 s from its submission), not before the call or after it.
            def interrupt() -> None:
                os.kill(os.getpid(), signal.SIGINT)
                sent.set()

            threading.Timer(0.05, interrupt).start()
            return fetch(*args, **kwargs)

        future.result = fetch_interrupted
        with pytest.raises(KeyboardInterrupt):
            engine.result(future)
        assert sent.is_set()
        assert future.done(), "the interrupt was raised inside the call, not after it"
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_closing_workers_failed_heartbeat_is_not_an_error_but_a_running_ones_is():
    """Stopping a local cluster under load, a worker's heartbeat in flight fails with its own
    connections; distributed logs that with a traceback. The filter drops it while the worker
    closes, keeps it while the worker runs, and every local worker has it."""
    import logging

    from distributed.core import Status

    from apc_controller.sweep.engine import HEARTBEAT_FAILED, ClosingHeartbeatFilter, Engine

    class _Worker:
        status = Status.running

    worker = _Worker()
    check = ClosingHeartbeatFilter(worker)
    record = logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1,
                               HEARTBEAT_FAILED + ".", None, None)  # fmt: skip
    other = logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1,
                              "Compute Failed", None, None)  # fmt: skip
    assert check.filter(record) and check.filter(other)
    for status in (Status.closing, Status.closing_gracefully, Status.closed):
        worker.status = status
        assert not check.filter(record) and check.filter(other)

    def has_filter() -> bool:
        return any(isinstance(f, ClosingHeartbeatFilter)
                   for f in logging.getLogger("distributed.worker").filters)  # fmt: skip

    with Engine(EngineConfig(workers=1)) as engine:
        assert list(engine.client.run(has_filter).values()) == [True]


def _dask_settings(keys: list[str]) -> tuple[dict[str, Any], str | None]:
    """On a worker: its Dask settings of ``keys``, and glibc's trim threshold variable."""
    import dask

    return {k: dask.config.get(k) for k in keys}, os.environ.get("MALLOC_TRIM_THRESHOLD_")


def test_the_local_clusters_workers_run_with_the_engines_dask_settings():
    """``LOCAL_CLUSTER_CONFIG`` is set in this process only; it must reach the workers the
    nanny spawns (their monitors and profiler run there), and the nanny must not set glibc's
    trim threshold in their environment."""
    from apc_controller.sweep.engine import LOCAL_CLUSTER_CONFIG, Engine

    assert "distributed.worker.memory.monitor-interval" in LOCAL_CLUSTER_CONFIG
    with Engine(EngineConfig(workers=1)) as engine:
        got = list(engine.client.run(_dask_settings, list(LOCAL_CLUSTER_CONFIG)).values())
    assert got == [(LOCAL_CLUSTER_CONFIG, None)]


def _hold(seconds: float) -> float:
    """A task that keeps its worker thread for ``seconds`` [s]."""
    import time

    time.sleep(seconds)
    return seconds


def _assigned(dask_scheduler: Any) -> tuple[list[int], int]:
    """On the scheduler: tasks each worker holds (running or waiting there), tasks still
    queued on the scheduler."""
    return sorted(len(ws.processing) for ws in dask_scheduler.workers.values()), len(
        dask_scheduler.queued
    )


def test_the_local_scheduler_gives_a_worker_its_next_point_only_when_it_is_free():
    """A point is a long task: one sent ahead to a busy worker waits there while another
    worker may already be idle (distributed's default ``worker-saturation`` of 1.1 gives a
    one-thread worker two). The local scheduler keeps every point not yet running in its own
    queue (tasks of one group larger than twice the threads are queued: a map's points are
    one group), so that the next free worker takes it."""
    import time

    from apc_controller.sweep.engine import Engine

    with Engine(EngineConfig(workers=2)) as engine:
        futures = engine.map_calls(_hold, [1.5] * 6)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            per_worker, queued = engine.client.run_on_scheduler(_assigned)
            if sum(per_worker) + queued == 6:
                break
            time.sleep(0.05)
        assert (per_worker, queued) == ([1, 1], 4)
        assert [engine.result(f) for f in futures] == [1.5] * 6
