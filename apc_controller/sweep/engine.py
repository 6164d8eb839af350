"""Where the trials run: a Dask distributed cluster (the sweep's one engine).

Without a scheduler address the sweep starts a :class:`~distributed.LocalCluster` of
``workers`` processes (one thread each) bound to 127.0.0.1, its dashboard (the scheduler's
HTTP server, always started; its pages need bokeh) and the workers' HTTP servers on 127.0.0.1
too, on free ports (``dashboard_address=None`` would mean 127.0.0.1:8787, and ``""``
0.0.0.0:8787); ``workers = 0`` runs one worker thread inside this process, still on loopback
TCP (the in-process protocol would start the worker's HTTP server on every interface).

With ``scheduler = "tcp://HOST:PORT"`` it connects to a running cluster (``dask scheduler`` +
``dask worker`` on any machines that have this package installed, or dask-jobqueue on a batch
system).

Each point of the map (one controller, phase and direction) is one task (:func:`run_point`):
the point's whole bisection runs on one worker, which sends every trial's result to the client
as it finishes, as a Dask event (:meth:`distributed.Worker.log_event`, on the sweep's topic and
on the point's own), so the client writes each trial when it ends. A worker keeps a
:class:`PushTrialRunner` per :class:`~apc_controller.sweep.trial.TrialSetup` it has seen (the
squat up to the push simulated once per worker, controller and phase), the least recently used
closed beyond :data:`MAX_RUNNERS`. A worker that dies loses only the trial it was running: the
scheduler gives the point to another worker (up to ``distributed.scheduler.allowed-failures``
times, default 3, for one point), which reads the trials the dead one had sent (the point's
topic, kept on the scheduler) and runs only the rest. One task per point rather than per trial:
a task costs the scheduler, the client and the worker about 10 ms of CPU (README, "How it
scales"), on the cores the trials need.
"""

from __future__ import annotations

import contextlib
import logging
import re
import signal
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from apc_controller.sweep.search import PointResult, bisection
from apc_controller.sweep.store import verdict_from_dict
from apc_controller.sweep.trial import PushTrialRunner, TrialSetup, force_vector
from msg_tools.errors import ConfigError

__all__ = [
    "MAX_RUNNERS",
    "Engine",
    "EngineConfig",
    "EngineError",
    "PointTask",
    "run_point",
    "run_trial",
    "runner_for",
]

MAX_RUNNERS = 12  #: runners a worker thread keeps (about 3 MB each)
#: Dask settings of the local cluster: a point is one long task and the queued points keep
#: every worker busy, so the statistical profiler (a stack sample every 10 ms, taking the GIL
#: from the trial), work stealing and the 20 ms event-loop tick are cost without use here.
#: The nanny's default ``MALLOC_TRIM_THRESHOLD_=65536`` for its workers is dropped: set, it also
#: fixes glibc's mmap threshold at 128 KiB, so that every trial's log arrays are mapped and
#: unmapped again, page fault by page fault (a trial ran 11 % slower with it in one process, and
#: the sum of 65 trials' times in two workers dropped from 10.96 s to 7.44 s without it).
#: A worker's event loop shares the trial's GIL and cores: with the default monitors it used
#: 4-6 % of a core beside each trial (its CPU time beyond the task's own, 0.24-0.38 s over 65
#: trials), most of it psutil reading /proc and /sys: the system monitor every 0.5 s (disk I/O
#: counters, open files, network) and the memory monitor every 0.1 s. The disk counters are
#: off, the system monitor samples every 5 s (the dashboard's worker plots are that coarse) and
#: the memory monitor every 1 s (still in time to pause or restart a worker that fills its
#: memory: a trial grows it by a few MB): 0.03-0.06 s over the same trials.
#: The scheduler hands a one-thread worker one point at a time (``worker-saturation`` 1.0;
#: distributed's 1.1 rounds up to two): a point sent ahead to a busy worker waits there while
#: another worker may be idle, which with 2 workers left them idle 7-12 % of a 65-trial map's
#: run (a plain process pool: 1-5 %); at 1.0, 3-7 %.
#: Workers of an external cluster get the same with a Dask config file (README).
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.scheduler.work-stealing": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.admin.system-monitor.disk": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.scheduler.worker-saturation": 1.0,
}
LOCAL_HOST = "127.0.0.1"
_ADDRESS = re.compile(r"^(tcp|tls)://(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")


class EngineError(ConfigError):
    """The cluster cannot be started or reached (bad address, no scheduler, no worker)."""


@dataclass(frozen=True)
class EngineConfig:
    """Which cluster runs the trials.

    Attributes:
        scheduler: address of a running scheduler (``tcp://HOST:PORT``); None: a local cluster.
        workers: processes of the local cluster (>= 0; 0: one worker thread in this process).
        dashboard_address: where the local cluster's dashboard listens (``HOST:PORT``, port 0
            for a free one).
        connect_timeout: how long to wait for the scheduler and its first worker [s] (> 0).
    """

    scheduler: str | None = None
    workers: int = 2
    dashboard_address: str = f"{LOCAL_HOST}:0"
    connect_timeout: float = 10.0

    def __post_init__(self) -> None:
        if self.scheduler is not None and not _ADDRESS.match(self.scheduler):
            raise EngineError(
                f"scheduler={self.scheduler!r} must be a scheduler address tcp://HOST:PORT"
            )
        if self.scheduler is not None:
            port = int(self.scheduler.rsplit(":", 1)[1])
            if not 1 <= port <= 65535:
                raise EngineError(f"scheduler={self.scheduler!r}: port {port} must be 1-65535")
        if not re.match(r"^[^:/\s]+:\d{1,5}$", self.dashboard_address):
            raise EngineError(
                f"dashboard_address={self.dashboard_address!r} must be HOST:PORT (port 0: free)"
            )
        if not (isinstance(self.workers, int) and self.workers >= 0):
            raise EngineError(f"workers={self.workers!r} must be an integer >= 0")
        if not self.connect_timeout > 0:
            raise EngineError(f"connect_timeout={self.connect_timeout} must be > 0 s")


# -- on the workers ----------------------------------------------------------------------------

_LOCAL = threading.local()


def _runners() -> OrderedDict[TrialSetup, PushTrialRunner]:
    runners = getattr(_LOCAL, "runners", None)
    if runners is None:
        runners = _LOCAL.runners = OrderedDict()
    return runners


def import_trials() -> None:
    """Load the trial's modules (the simulator, Pinocchio) before the first trial needs them."""
    import apc_controller.sweep.trial  # noqa: F401


def runner_for(setup: TrialSetup) -> PushTrialRunner:
    """This thread's runner of ``setup``: built (the squat up to the push simulated) the first
    time, kept for the next trials; the least recently used closed beyond :data:`MAX_RUNNERS`."""
    runners = _runners()
    runner = runners.get(setup)
    if runner is None:
        runner = runners[setup] = setup.runner()
        while len(runners) > MAX_RUNNERS:
            runners.popitem(last=False)[1].close()
    else:
        runners.move_to_end(setup)
    return runner


def run_trial(setup: TrialSetup, force: Sequence[float]) -> dict[str, Any]:
    """One trial, on a worker: the verdict of pushing ``setup``'s robot with ``force`` (3,) [N].

    Returns:
        ``verdict`` (:meth:`SurvivalVerdict.to_dict`), ``wall_time_s`` of the trial,
        ``build_time_s`` (the pre-push squat, when this call had to simulate it; else 0),
        ``worker`` (the worker's address, ``local`` outside a worker), ``task`` (the Dask key
        of the point's task, None outside one) and ``restore`` (how the controller was
        restored, :attr:`PushTrialRunner.controller_restore`).
    """
    t0 = time.perf_counter()
    runner = runner_for(setup)
    t1 = time.perf_counter()
    verdict, _ = runner.trial(tuple(force))
    worker, task = _where()
    return {
        "verdict": verdict.to_dict(),
        "wall_time_s": time.perf_counter() - t1,
        "build_time_s": t1 - t0,
        "worker": worker,
        "task": task,
        "restore": runner.controller_restore,
    }


def _where() -> tuple[str, str | None]:
    """(worker address, key of the running task); ``("local", None)`` outside a worker."""
    try:
        from distributed import get_worker

        current = get_worker()
        return current.address, str(current.get_current_task())
    except (ImportError, ValueError):
        return "local", None


@dataclass(frozen=True)
class PointTask:
    """One point's search, as a task: what :func:`run_point` needs.

    Attributes:
        point: the point's number in the sweep (events name it).
        setup: the robot, controller and push phase.
        angle: push direction [deg] from +x towards +y.
        bound: the point's capture-point bound [N] (the first bracket).
        resolution: force grid [N]; bracket_factor, max_force [N]: as in
            :func:`~apc_controller.sweep.search.bisection`.
        known: verdicts (:meth:`SurvivalVerdict.to_dict`) by grid index that an earlier run
            recorded (a resume): taken, not run again.
        topics: (the sweep's topic, the point's topic) of the trial events; empty: none sent.
    """

    point: int
    setup: TrialSetup
    angle: float
    bound: float
    resolution: float
    bracket_factor: float
    max_force: float
    known: tuple[tuple[int, dict[str, Any]], ...] = ()
    topics: tuple[str, ...] = ()


def _sent_before(topic: str) -> dict[int, dict[str, Any]]:
    """Trials of this point that an earlier attempt of its task sent (a worker that died in the
    middle), by grid index; empty on the first attempt or outside a worker."""
    try:
        from distributed import get_client

        events = get_client().get_events(topic)
    except (ImportError, ValueError):
        return {}
    return {int(msg["index"]): msg for _, msg in events}


def run_point(task: PointTask) -> dict[str, Any]:
    """One point's whole bisection, on a worker; every trial it runs is sent as an event
    ``{"point", "index", "force", **run_trial(...)}`` on ``task.topics`` as soon as it ends.

    Returns:
        ``result`` (:class:`~apc_controller.sweep.search.PointResult`) and ``trials``: every
        trial of the search in order, ``(index, origin, record)`` with origin ``ran`` (here),
        ``sent`` (by an earlier attempt of this task) or ``known`` (from ``task.known``;
        record None).
    """
    known = dict(task.known)
    sent = _sent_before(task.topics[-1]) if task.topics else {}
    worker = None
    if task.topics:
        from distributed import get_worker

        worker = get_worker()
    search = bisection(task.bound, task.resolution, task.bracket_factor, task.max_force)
    trials: list[tuple[int, str, dict[str, Any] | None]] = []
    try:
        index = next(search)
        while True:
            if index in known:
                trials.append((index, "known", None))
                verdict = known[index]
            elif index in sent:
                trials.append((index, "sent", sent[index]))
                verdict = sent[index]["verdict"]
            else:
                force = index * task.resolution
                record = {"point": task.point, "index": index, "force": force,
                          **run_trial(task.setup, force_vector(task.angle, force))}  # fmt: skip
                if worker is not None:
                    worker.log_event(list(task.topics), record)
                trials.append((index, "ran", record))
                verdict = record["verdict"]
            index = search.send(verdict_from_dict(verdict))
    except StopIteration as done:
        result: PointResult = done.value
    return {"result": result, "trials": trials}


#: What a worker logs, with a traceback, when a heartbeat to the scheduler fails.
HEARTBEAT_FAILED = "Failed to communicate with scheduler during heartbeat"


class ClosingHeartbeatFilter(logging.Filter):
    """Drops a worker's failed-heartbeat error while that worker is closing.

    Stopping a local cluster under load (Ctrl-C, the end of a sweep), a worker's heartbeat can be
    in flight when the worker closes its connections; distributed then logs the aborted call as
    an ERROR with a traceback (measured once in a fresh-clone CI run with one core busy: the
    traceback came after ``apc_sweep``'s own "interrupted ... resume with" lines). The worker is
    shutting down on purpose, so nothing failed; a heartbeat that fails while it runs is kept.
    """

    def __init__(self, worker: Any) -> None:
        super().__init__()
        self._worker = worker

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.getMessage().startswith(HEARTBEAT_FAILED):
            return True
        status = getattr(getattr(self._worker, "status", None), "name", "")
        return status not in ("closing", "closing_gracefully", "closed")


def _quiet_closing_plugin() -> Any:
    """A worker plugin that installs :class:`ClosingHeartbeatFilter` in every worker of the local
    cluster, those the nannies restart too."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class QuietClosing(WorkerPlugin):
        name = "apc-quiet-closing"

        def setup(self, worker: Any) -> None:
            logging.getLogger("distributed.worker").addFilter(ClosingHeartbeatFilter(worker))

    return QuietClosing()


# -- on the client -----------------------------------------------------------------------------


@contextlib.contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """Ignore SIGINT while the local workers are spawned (they inherit it): Ctrl-C in a
    terminal reaches the whole process group, and it is the sweep that stops the cluster, after
    it has saved what finished, not each worker with a traceback of its own."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _interrupts_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM during a blocking call into distributed, and act on them (the
    handler they had: KeyboardInterrupt for Ctrl-C) once it returns.

    distributed's ``sync()`` (behind ``future.result()``, ``client.cancel()``) schedules a
    cancel callback when a KeyboardInterrupt lands in its wait; landing before the call has
    started, that callback fails with a NameError and tornado prints its traceback (distributed
    2026.11.0, seen in 1 of ~10 fresh-clone Ctrl-C tests). A held signal waits at most one such
    call: the result of a finished future, or a cancel."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []

    def hold(signum: int, frame: object) -> None:
        held.append(signum)

    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {sig: signal.signal(sig, hold) for sig in signals}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if held:
            handler = previous[held[0]]
            if callable(handler):
                handler(held[0], None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(held[0])


class Engine:
    """A connection to the cluster that runs the trials (a context manager).

    Args:
        config: which cluster.

    Raises:
        EngineError: the cluster cannot be started or reached, or has no worker in time.
    """

    def __init__(self, config: EngineConfig) -> None:
        t0 = time.perf_counter()  # distributed's import (~0.7 s here) is part of the start
        import dask
        from distributed import Client, LocalCluster

        self.config = config
        self._cluster: Any = None
        self.client: Any = None
        self._token = uuid.uuid4().hex[:8]
        self._count = 0
        self.close_time = 0.0  #: [s] that :meth:`close` took to stop the cluster
        try:
            if config.scheduler is not None:
                self.client = Client(
                    config.scheduler, timeout=config.connect_timeout, set_as_default=False
                )
                self.client.wait_for_workers(1, timeout=config.connect_timeout)
            else:
                in_process = config.workers == 0
                with dask.config.set(LOCAL_CLUSTER_CONFIG), _workers_ignore_sigint():
                    self._cluster = LocalCluster(
                        n_workers=1 if in_process else config.workers,
                        threads_per_worker=1,
                        processes=not in_process,
                        protocol="tcp",
                        host=LOCAL_HOST,
                        dashboard_address=config.dashboard_address,
                        worker_dashboard_address=f"{LOCAL_HOST}:0",
                        silence_logs=logging.ERROR,
                    )
                self.client = Client(self._cluster, set_as_default=False)
                self.client.register_plugin(_quiet_closing_plugin())
            self.client.run(import_trials)  # on every worker, counted in the start time
        except Exception as exc:  # a bad address, a refused or timed-out connection
            self.close()
            where = config.scheduler or "a local cluster"
            raise EngineError(f"cannot use {where}: {type(exc).__name__}: {exc}") from exc
        self.start_time = time.perf_counter() - t0  #: [s] to start or reach the cluster

    def slots(self) -> int:
        """Worker threads in the cluster now."""
        return max(1, sum(self.client.nthreads().values()))

    @property
    def dashboard_link(self) -> str | None:
        """The dashboard's URL, None if the cluster has none (its pages need bokeh)."""
        try:
            info = self.client.scheduler_info()
        except Exception:  # the link is a nicety: never fail on it
            return None
        if "dashboard" not in info.get("services", {}):
            return None
        return str(self.client.dashboard_link)

    def describe(self) -> str:
        """One line: which cluster, how many workers."""
        workers = self.client.nthreads()
        if self.config.scheduler is not None:
            return (
                f"scheduler {self.config.scheduler}: {len(workers)} worker(s), "
                f"{sum(workers.values())} thread(s)"
            )
        if self.config.workers == 0:
            return "one worker thread in this process"
        return f"local cluster of {len(workers)} worker process(es) on {LOCAL_HOST}"

    def topic(self, name: str) -> str:
        """A Dask event topic of this engine's own (``name`` made unique to this run)."""
        return f"apc-{name}-{self._token}"

    def subscribe(self, topic: str, handler: Any) -> None:
        """Call ``handler(event)`` (on the client's event loop thread) for every event sent on
        ``topic`` from now on; ``event`` is ``(time, message)``."""
        self.client.subscribe_topic(topic, handler)

    def unsubscribe(self, topic: str) -> None:
        if self.client is not None:
            with contextlib.suppress(Exception):  # shutting down anyway
                self.client.unsubscribe_topic(topic)

    def submit_points(self, tasks: Sequence[PointTask]) -> list[Any]:
        """Start every point's search (:func:`run_point`); returns their futures, in order
        (:meth:`map_calls`: one batch, queued on the scheduler)."""
        keys = [f"apc-point-{self._token}-{task.point}" for task in tasks]
        return self.map_calls(run_point, tasks, keys=keys)

    def map_calls(
        self, function: Any, *arguments: Sequence[Any], keys: Sequence[str] | None = None
    ) -> list[Any]:
        """Run ``function(a, b, ...)`` on the cluster for every ``(a, b, ...)`` of
        ``zip(*arguments)``, each a long task of its own (one point's search, one point's
        optimal bound); returns their futures, in order.

        All go to the scheduler in one message, as one group: a group larger than twice the
        cluster's threads is queued on the scheduler and handed out a task at a time as
        threads free up (:data:`LOCAL_CLUSTER_CONFIG`'s ``worker-saturation``), where tasks
        submitted one by one are, until the group has grown that large, assigned to workers
        at once, two to a worker of one thread: a worker's second point then waits behind its
        first while another worker may be idle.
        """
        columns = [list(a) for a in arguments]
        n = len(columns[0]) if columns else 0
        if any(len(c) != n for c in columns) or (keys is not None and len(keys) != n):
            raise ValueError("map_calls: every argument sequence (and keys) must be as long")
        if n == 0:
            return []
        if keys is None:
            keys = [f"apc-{function.__name__}-{self._token}-{self._count + i}"
                    for i in range(1, n + 1)]  # fmt: skip
        self._count += n
        return list(self.client.map(function, *columns, key=list(keys), pure=False))

    def result(self, future: Any) -> Any:
        """The result of a finished task's ``future`` (its exception raised); a Ctrl-C that
        arrives meanwhile is raised as KeyboardInterrupt once the call has returned."""
        with _interrupts_held():
            return future.result()

    def cancel(self, futures: Sequence[Any]) -> None:
        """Drop tasks that are queued or running (their results are not wanted)."""
        if futures and self.client is not None:
            with _interrupts_held():
                try:
                    self.client.cancel(list(futures))
                except Exception:  # shutting down anyway
                    pass

    def close(self) -> None:
        """Disconnect; stop the local cluster if this engine started it (``close_time`` [s]: how
        long that took). Idempotent."""
        client, cluster = self.client, self._cluster
        self.client = self._cluster = None
        t0 = time.perf_counter()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        if client is not None or cluster is not None:
            self.close_time = time.perf_counter() - t0

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
