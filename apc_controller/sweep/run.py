"""The sweep itself: every point's search run as one task on the engine, every trial recorded.

Each point (controller, phase, direction) is a :func:`~apc_controller.sweep.search.bisection`
that runs whole on one worker (:func:`~apc_controller.sweep.engine.run_point`); the points are
all submitted at once, in map order, and the scheduler hands them to the workers as they free
up, so the workers always have work and neighbouring points share a controller and phase (a
worker simulates each squat once). Every trial's result comes back as an event when it
finishes and is appended to the trial file at once (:mod:`~apc_controller.sweep.store`); on a
resume each point is given the verdicts found there and runs only the others. A trial's
verdict does not depend on the worker that ran it, so the map is the same on any cluster, on
one thread, and resumed or not.
"""

from __future__ import annotations

import json
import math
import queue
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from apc_controller.sweep.bounds import attach_bounds, capture_point_table
from apc_controller.sweep.engine import Engine, EngineConfig, PointTask
from apc_controller.sweep.progress import Progress, SweepStatus
from apc_controller.sweep.search import PointResult
from apc_controller.sweep.settings import (
    SweepSettings,
    direction_key,
    load_base,
    sweep_sim_config,
)
from apc_controller.sweep.store import TrialKey, TrialStore, provenance
from apc_controller.sweep.tables import summarize
from apc_controller.sweep.trial import TrialSetup
from apc_controller.sweep.variants import variant_table
from msg_tools.errors import ApcError, ConfigError

__all__ = ["SCHEMA", "SweepInterruptedError", "run_sweep"]

SCHEMA = "apc_sweep/1"


class SweepInterruptedError(ApcError):
    """The sweep stopped before the end (Ctrl-C); its trial file holds what had finished.

    Attributes:
        trials: trials in the trial file; output: its directory (None without one).
    """

    def __init__(self, trials: int, output: Path | None) -> None:
        where = f"; resume with: apc_sweep --resume {output}" if output is not None else ""
        super().__init__(f"interrupted with {trials} trials done{where}")
        self.trials = trials
        self.output = output


@dataclass
class _Point:
    """One point of the map and what is known of its search so far."""

    controller: str
    phase: str
    angle: float
    bound: float
    setup: TrialSetup
    run: int = 0  # trials of this point recorded, resumed included
    wall: float = 0.0
    build: float = 0.0
    workers: set[str] = field(default_factory=set)

    @property
    def where(self) -> tuple[str, str, str]:
        """(controller, phase, direction key)."""
        return (self.controller, self.phase, direction_key(self.angle))

    def key(self, index: int) -> TrialKey:
        return (*self.where, index)


def _expected_trials(bound: float, settings: SweepSettings) -> int:
    """A point's trials before any has finished: the zero push, the first bracket, log2 halvings."""
    top = math.ceil(settings.bracket_factor * bound / settings.resolution)
    return 2 + math.ceil(math.log2(max(2, top)))


def run_sweep(
    settings: SweepSettings,
    engine: EngineConfig | None = None,
    output: Path | None = None,
    resume: bool = False,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run the whole map; returns the sweep.json document.

    Args:
        settings: what to sweep.
        engine: where the trials run (default: a local cluster of 2 processes).
        output: directory of the trial file (None: keep nothing on disk).
        resume: continue the sweep whose trial file is in ``output`` (its settings must be
            ``settings``); else ``output`` must not hold one yet.
        progress: where progress goes (default: a bar on a terminal, lines otherwise).

    Raises:
        ConfigError: an unknown controller, a bad scenario, an output that already holds a
            sweep, a resume of something else, a cluster that cannot be used.
        SweepInterruptedError: Ctrl-C (the trial file keeps what had finished).
        ApcError: a trial failed (its traceback in the message).
    """
    engine = engine if engine is not None else EngineConfig()
    progress = progress if progress is not None else Progress()
    t_start = time.perf_counter()
    source = provenance()  # before the run: the code that is measured
    scenario = load_base(settings.scenario)
    table = variant_table()
    unknown = [c for c in settings.controllers if c not in table]
    if unknown:
        raise ConfigError(f"unknown controller(s) {unknown}; available: {list(table)}")
    sim = sweep_sim_config(scenario.sim, settings)
    survival = replace(settings.survival, sim_fall_tilt_deg=sim.fall_tilt_deg)
    settings = replace(settings, survival=survival)
    bounds = capture_point_table(scenario.controller, settings)
    points = deque(
        _Point(
            name, phase, angle, bounds[phase]["directions"][direction_key(angle)]["force"],
            TrialSetup(
                sim, table[name].apply(scenario.controller), settings.phases[phase], survival,
                settings.push_link, settings.push_offset, settings.push_duration,
            ),
        )  # fmt: skip
        for name in settings.controllers
        for phase in settings.phases
        for angle in settings.directions
    )
    store: TrialStore | None = None
    if output is not None and resume:
        store = TrialStore.open(output, engine=_engine_label(engine))
        if store.header["settings"] != json.loads(json.dumps(settings.to_dict())):
            store.close()
            raise ConfigError(f"--resume {output}: its settings are not this sweep's")
    elif output is not None:
        store = TrialStore.create(output, settings.to_dict(), engine=_engine_label(engine))
    try:
        with Engine(engine) as cluster:
            progress.message(f"engine: {cluster.describe()} (started in "
                             f"{cluster.start_time:.1f} s)")  # fmt: skip
            link = cluster.dashboard_link
            if link:
                progress.message(f"dashboard: {link}" + ("" if _has_bokeh() else
                                 " (its pages need bokeh: pip install bokeh)"))  # fmt: skip
            driver = _Driver(settings, points, cluster, store, progress)
            progress.message(
                f"{driver.total} points: {len(settings.controllers)} controllers x "
                f"{len(settings.phases)} phases x {len(settings.directions)} directions, "
                f"resolution {settings.resolution:g} N"
                + (f", {len(store.trials)} trials from earlier runs" if store and resume else "")
            )
            t_run = time.perf_counter()
            results = driver.run()
            engine_run = time.perf_counter() - t_run
            for (_, phase, key), rec in results.items():
                attach_bounds(rec, bounds[phase]["directions"][key])
                rec["tilt_target_met"] = rec["verdict"]["max_tilt_deg"] < survival.target_tilt_deg
            engine_label = cluster.describe()
            slots = cluster.slots()
            engine_start = cluster.start_time
    finally:
        if store is not None:
            store.close()
    wall = time.perf_counter() - t_start
    doc = {
        "schema": SCHEMA,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "wall_time_s": wall,
        "engine": engine_label,
        "engine_start_s": engine_start,
        "engine_close_s": cluster.close_time,
        "engine_run_s": engine_run,  # the first point submitted -> the last point's result
        "workers": slots,
        "trials": driver.trials_done,
        "trials_resumed": driver.trials_resumed,
        "source": source,
        "settings": settings.to_dict(),
        "controllers": {name: table[name].to_dict() for name in settings.controllers},
        "capture_point": bounds,
        "results": {
            c: {ph: {direction_key(a): results[(c, ph, direction_key(a))]
                     for a in settings.directions} for ph in settings.phases}
            for c in settings.controllers
        },  # fmt: skip
    }
    doc["summary"] = summarize(doc)
    progress.message(
        f"done: {driver.total} points, {driver.trials_done} trials "
        f"({driver.trials_resumed} from earlier runs) in {wall:.1f} s wall time"
    )
    return doc


def _has_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def _engine_label(engine: EngineConfig) -> str:
    if engine.scheduler is not None:
        return engine.scheduler
    return "in-process" if engine.workers == 0 else f"local:{engine.workers}"


class _Driver:
    """Submits every point's search, records each trial as its event arrives, and each point's
    result as its task ends."""

    def __init__(
        self,
        settings: SweepSettings,
        points: deque[_Point],
        engine: Engine,
        store: TrialStore | None,
        progress: Progress,
    ) -> None:
        self.settings = settings
        self.points = list(points)
        self.total = len(points)
        self.engine = engine
        self.store = store
        self.known: dict[TrialKey, dict] = dict(store.trials) if store is not None else {}
        self.progress = progress
        self.pending: dict[Any, int] = {}  # future -> point number
        self.open: list[_Point] = []
        self.results: dict[tuple[str, str, str], dict[str, Any]] = {}
        self.trials_done = 0
        self.trials_resumed = 0
        self.first_guess = {id(pt): _expected_trials(pt.bound, settings) for pt in points}
        # What the client's thread hands over: ("trial", event) and ("done", future).
        self.events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.t0 = time.perf_counter()

    def run(self) -> dict[tuple[str, str, str], dict[str, Any]]:
        topic = self.engine.topic("trials")
        self.engine.subscribe(topic, lambda event: self.events.put(("trial", event[1])))
        earlier: dict[tuple[str, str, str], list[tuple[int, dict]]] = {}
        for (*where, index), rec in self.known.items():
            earlier.setdefault(tuple(where), []).append((index, rec["verdict"]))
        try:
            tasks = []
            for n, point in enumerate(self.points):
                self.open.append(point)
                known = tuple(earlier.get(point.where, ()))
                self.trials_done += len(known)
                self.trials_resumed += len(known)
                point.run = len(known)
                tasks.append(PointTask(
                    n, point.setup, point.angle, point.bound, self.settings.resolution,
                    self.settings.bracket_factor, self.settings.max_force, known,
                    (topic, self.engine.topic(f"point-{n}")),
                ))  # fmt: skip
            for n, future in enumerate(self.engine.submit_points(tasks)):
                self.pending[future] = n
                future.add_done_callback(lambda f: self.events.put(("done", f)))
            while self.pending:
                # A point's trials arrive before its end (one stream from the scheduler).
                try:
                    kind, item = self.events.get(timeout=1.0)
                except queue.Empty:
                    continue
                self._handle(kind, item)
        except KeyboardInterrupt:
            self.engine.cancel(list(self.pending))
            self._drain()  # what has arrived is kept
            raise SweepInterruptedError(
                len(self.store.trials) if self.store else self.trials_done,
                self.store.path.parent if self.store else None,
            ) from None
        except BaseException:
            self.engine.cancel(list(self.pending))
            raise
        finally:
            self.engine.unsubscribe(topic)
        self.progress.close(self.status())
        return self.results

    def _handle(self, kind: str, item: Any) -> None:
        if kind == "trial":
            self._record(self.points[int(item["point"])], item)
        elif item in self.pending:
            self._point_done(item)
        else:
            return  # a cancelled point
        self.progress.update(self.status())

    def _drain(self) -> None:
        """Record the trials that have arrived (not the points' ends)."""
        while True:
            try:
                kind, item = self.events.get_nowait()
            except queue.Empty:
                return
            if kind == "trial":
                self._record(self.points[int(item["point"])], item)

    def _record(self, point: _Point, event: dict[str, Any]) -> None:
        """One trial of ``point`` (an event, or from its task's result), once."""
        key = point.key(int(event["index"]))
        if key in self.known:
            return
        record = {k: v for k, v in event.items() if k not in ("point", "index")}
        self.known[key] = record
        if self.store is not None:
            self.store.add(key, record)
        point.run += 1
        point.wall += record["wall_time_s"]
        point.build += record["build_time_s"]
        point.workers.add(record["worker"])
        self.trials_done += 1

    def _point_done(self, future: Any) -> None:
        n = self.pending.pop(future)
        point = self.points[n]
        try:
            out = self.engine.result(future)
        except Exception as exc:
            raise ApcError(f"point {point.where} failed: {type(exc).__name__}: {exc}") from exc
        for _, origin, record in out["trials"]:
            if origin != "known":  # an event lost or still on its way: recorded from here
                self._record(point, record)
        self._finish(point, out["result"])

    def _finish(self, point: _Point, result: PointResult) -> None:
        self.open.remove(point)
        rec: dict[str, Any] = {
            "controller": point.controller,
            "phase": point.phase,
            "direction_deg": point.angle,
            "force": result.force,
            "fail_force": result.fail_force,
            "capped": result.capped,
            "baseline_failed": result.baseline_failed,
            "trials": result.trials,
            "verdict": result.verdict.to_dict(),
            "fail_verdict": None if result.fail_verdict is None else result.fail_verdict.to_dict(),
            "wall_time_s": point.wall,
            "prepush_time_s": point.build,
            "workers": sorted(point.workers),
        }
        self.results[(point.controller, point.phase, direction_key(point.angle))] = rec

    def _finished(self) -> Iterator[dict[str, Any]]:
        return iter(self.results.values())

    def status(self) -> SweepStatus:
        """Where the sweep is (for the progress display)."""
        done = list(self._finished())
        mean = sum(len(r["trials"]) for r in done) / len(done) if len(done) >= 3 else None
        expected = sum(len(r["trials"]) for r in done)
        for point in self.open:
            guess = mean if mean is not None else self.first_guess[id(point)]
            expected += max(point.run + 1, int(round(guess)))
        by: dict[str, list[float]] = {}
        for r in done:
            by.setdefault(r["controller"], []).append(r["force"])
        best = sorted(((c, sum(f) / len(f)) for c, f in by.items()), key=lambda x: -x[1])[:3]
        return SweepStatus(
            trials_done=self.trials_done,
            trials_expected=max(expected, self.trials_done),
            trials_resumed=self.trials_resumed,
            points_done=len(done),
            points_total=self.total,
            elapsed=time.perf_counter() - self.t0,
            best=tuple(best),
        )
