"""The sweep itself: every point's search driven one trial at a time on the engine.

Each point (controller, phase, direction) is a :func:`~apc_controller.sweep.search.bisection`.
The driver keeps about twice as many points open as the cluster has worker threads, each with
one trial on the cluster (a search needs its last verdict to choose the next force), and opens
the next point, in map order, when one finishes; so the workers always have work, and the open
points share a few controllers and phases (a worker simulates each squat once). Every result is
appended to the trial file when it arrives (:mod:`~apc_controller.sweep.store`); on a resume
the searches read the verdicts they find there instead of running the trials again. A trial's
verdict does not depend on the worker that ran it, so the map is the same on any cluster, on
one thread, and resumed or not.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from apc_controller.survival import SurvivalVerdict
from apc_controller.sweep.bounds import attach_bounds, capture_point_table
from apc_controller.sweep.engine import Engine, EngineConfig
from apc_controller.sweep.progress import Progress, SweepStatus
from apc_controller.sweep.search import PointResult, Search, bisection
from apc_controller.sweep.settings import (
    SweepSettings,
    direction_key,
    load_base,
    sweep_sim_config,
)
from apc_controller.sweep.store import TrialKey, TrialStore, provenance, verdict_from_dict
from apc_controller.sweep.tables import summarize
from apc_controller.sweep.trial import TrialSetup, force_vector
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
    """One open search."""

    controller: str
    phase: str
    angle: float
    bound: float
    setup: TrialSetup
    search: Search
    started: bool = False
    run: int = 0  # trials of this point done, resumed included
    wall: float = 0.0
    build: float = 0.0
    workers: set[str] = field(default_factory=set)

    def key(self, index: int) -> TrialKey:
        return (self.controller, self.phase, direction_key(self.angle), index)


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
            bisection(
                bounds[phase]["directions"][direction_key(angle)]["force"],
                settings.resolution, settings.bracket_factor, settings.max_force,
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
            results = driver.run()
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
    """Drives the searches (one trial in flight per open point) and records the results."""

    def __init__(
        self,
        settings: SweepSettings,
        points: deque[_Point],
        engine: Engine,
        store: TrialStore | None,
        progress: Progress,
    ) -> None:
        self.settings = settings
        self.queue = points
        self.total = len(points)
        self.engine = engine
        self.store = store
        self.known: dict[TrialKey, dict] = dict(store.trials) if store is not None else {}
        self.progress = progress
        self.window = 2 * engine.slots()
        self.inflight: dict[Any, tuple[_Point, int]] = {}
        self.open: list[_Point] = []
        self.results: dict[tuple[str, str, str], dict[str, Any]] = {}
        self.trials_done = 0
        self.trials_resumed = 0
        self.first_guess = {id(pt): _expected_trials(pt.bound, settings) for pt in points}
        self.t0 = time.perf_counter()

    def run(self) -> dict[tuple[str, str, str], dict[str, Any]]:
        from distributed import as_completed

        completed = as_completed(loop=self.engine.client.loop)
        try:
            self._fill(completed)
            for future in completed:
                point, index = self.inflight.pop(future)
                try:
                    out = self.engine.result(future)
                except Exception as exc:
                    key = point.key(index)
                    raise ApcError(f"trial {key} failed: {type(exc).__name__}: {exc}") from exc
                record = {"force": index * self.settings.resolution, **out}
                if self.store is not None:
                    self.store.add(point.key(index), record)
                point.wall += out["wall_time_s"]
                point.build += out["build_time_s"]
                point.workers.add(out["worker"])
                self.trials_done += 1
                self._advance(point, completed, verdict_from_dict(out["verdict"]))
                self._fill(completed)
                self.progress.update(self.status())
        except KeyboardInterrupt:
            self.engine.cancel(list(self.inflight))
            raise SweepInterruptedError(
                len(self.store.trials) if self.store else self.trials_done,
                self.store.path.parent if self.store else None,
            ) from None
        except BaseException:
            self.engine.cancel(list(self.inflight))
            raise
        self.progress.close(self.status())
        return self.results

    def _fill(self, completed: Any) -> None:
        while len(self.inflight) < self.window and self.queue:
            point = self.queue.popleft()
            self.open.append(point)
            self._advance(point, completed, None)

    def _advance(self, point: _Point, completed: Any, verdict: SurvivalVerdict | None) -> None:
        """Feed ``verdict`` to the point's search and run what it asks next, from the trial
        file when it is there, on the cluster otherwise."""
        while True:
            try:
                if point.started:
                    point.run += 1
                    index = point.search.send(verdict)  # type: ignore[arg-type]
                else:
                    point.started = True
                    index = next(point.search)
            except StopIteration as done:
                self._finish(point, done.value)
                return
            known = self.known.get(point.key(index))
            if known is None:
                force = force_vector(point.angle, index * self.settings.resolution)
                future = self.engine.submit(point.setup, force)
                self.inflight[future] = (point, index)
                completed.add(future)
                return
            verdict = verdict_from_dict(known["verdict"])
            self.trials_done += 1
            self.trials_resumed += 1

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
        for point in [*self.open, *self.queue]:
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
