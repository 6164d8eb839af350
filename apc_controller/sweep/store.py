"""The sweep's trial file: every trial appended as it finishes, so a sweep can be resumed.

``<output>/trials.jsonl`` holds JSON lines. The first is the header (``kind: header``: schema,
the sweep's settings, the source it ran and when); each later run of the same sweep
(``--resume``) adds a ``kind: run`` line with its own source and engine; each finished trial is
a ``kind: trial`` line (controller, phase, direction, grid index and force, the verdict, and
where and how long it ran), written and flushed when its result arrives. A line cut short by a
crash is dropped when the file is opened again.

A resume reads the trials back (:meth:`TrialStore.open`) and the searches take their verdicts
from them instead of running them again, so a resumed sweep asks for the same trials in the
same order and ends with the same results as one that ran through.
"""

from __future__ import annotations

import json
import math
import platform
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from apc_controller.survival import SurvivalVerdict
from msg_tools.errors import ConfigError

__all__ = [
    "STORE_SCHEMA",
    "TRIALS_FILE",
    "NotASweepError",
    "TrialKey",
    "TrialStore",
    "provenance",
    "verdict_from_dict",
]

STORE_SCHEMA = "apc_sweep.trials/1"
TRIALS_FILE = "trials.jsonl"

#: (controller, phase, direction key, grid index) of one trial.
TrialKey = tuple[str, str, str, int]


class NotASweepError(ConfigError):
    """A directory (or file) that does not hold a sweep's trial file."""


def provenance() -> dict[str, Any]:
    """The source the sweep ran: git commit and the modified or new files of the packages (the
    map is only as final as the controller it measured), Python, the host and dask."""
    root = Path(__file__).resolve().parents[2]
    out: dict[str, Any] = {"python": sys.version.split()[0], "host": platform.node()}
    try:
        import distributed

        out["dask_distributed"] = distributed.__version__
    except ImportError:  # pragma: no cover - a dependency of the sim extra
        pass
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        )
        status = subprocess.run(
            ["git", "status", "--porcelain", "--", "apc_controller", "sim_bridge", "urdf"],
            cwd=root, capture_output=True, text=True, timeout=10,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return out
    if commit.returncode == 0:
        out["git_commit"] = commit.stdout.strip()
        out["uncommitted"] = [line[3:] for line in status.stdout.splitlines() if line.strip()]
    return out


def verdict_from_dict(doc: Mapping[str, Any]) -> SurvivalVerdict:
    """The verdict :meth:`SurvivalVerdict.to_dict` wrote (None recovery error back to NaN)."""
    error = doc["recovery_error"]
    return SurvivalVerdict(
        survived=bool(doc["survived"]),
        reason=str(doc["reason"]),
        max_tilt=float(doc["max_tilt"]),
        touched=bool(doc["touched"]),
        recovery_error=math.nan if error is None else float(error),
        check_time=float(doc["check_time"]),
        failure_time=None if doc["failure_time"] is None else float(doc["failure_time"]),
        steps=int(doc["steps"]),
    )


def _stamp() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


class TrialStore:
    """The trial file of one sweep, open for appending.

    Use :meth:`create` for a new sweep and :meth:`open` to resume one.

    Attributes:
        path: the file.
        header: its first line (``settings``, ``source``, ``created``).
        trials: the trials in the file, by :data:`TrialKey` (the first line of a key wins).
        run: the number of this run (1 for the one that created the file).
    """

    def __init__(self, path: Path, header: dict[str, Any], trials: dict[TrialKey, dict],
                 run: int, stream: IO[str]) -> None:  # fmt: skip
        self.path = path
        self.header = header
        self.trials = trials
        self.run = run
        self._stream: IO[str] | None = stream

    @classmethod
    def create(cls, directory: Path, settings: Mapping[str, Any], engine: str) -> TrialStore:
        """Start the trial file of a new sweep in ``directory`` (created if missing).

        Raises:
            ConfigError: the directory already holds a trial file (resume it or remove it).
        """
        path = Path(directory) / TRIALS_FILE
        if path.exists():
            raise ConfigError(
                f"{directory} already holds a sweep ({TRIALS_FILE}): continue it with "
                f"--resume {directory}, or remove it"
            )
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            stream = open(path, "x", encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot create {path}: {exc}") from exc
        header = {
            "kind": "header",
            "schema": STORE_SCHEMA,
            "created": _stamp(),
            "settings": dict(settings),
            "source": provenance(),
            "engine": engine,
        }
        store = cls(path, header, {}, 1, stream)
        store._write(header)
        return store

    @staticmethod
    def read(directory: Path) -> tuple[dict[str, Any], dict[TrialKey, dict], int]:
        """The header, the trials and the number of runs of the trial file in ``directory``.

        Raises:
            NotASweepError: no trial file there, or one that is not a sweep's.
        """
        return TrialStore._read(Path(directory))[:3]

    @staticmethod
    def _read(directory: Path) -> tuple[dict[str, Any], dict[TrialKey, dict], int, str, str]:
        path = directory / TRIALS_FILE
        if not directory.is_dir():
            raise NotASweepError(f"--resume {directory}: not a directory")
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise NotASweepError(f"--resume {directory}: no sweep there ({exc.strerror})") from exc
        lines = text.split("\n")
        complete, tail = lines[:-1], lines[-1]  # tail: "" or a line cut short by a crash
        try:
            header = json.loads(complete[0]) if complete else None
        except ValueError:
            header = None
        if not isinstance(header, dict) or header.get("schema") != STORE_SCHEMA:
            raise NotASweepError(f"--resume {directory}: {path.name} is not a sweep's trial file")
        trials: dict[TrialKey, dict] = {}
        runs = 1
        for number, line in enumerate(complete[1:], start=2):
            try:
                rec = json.loads(line)
                if rec["kind"] == "run":
                    runs += 1
                elif rec["kind"] == "trial":
                    key = (rec["controller"], rec["phase"], rec["direction"], int(rec["index"]))
                    trials.setdefault(key, rec)
            except (ValueError, KeyError, TypeError) as exc:
                raise NotASweepError(f"{path}:{number}: not a trial line ({exc})") from exc
        return header, trials, runs, text, tail

    @classmethod
    def open(cls, directory: Path, engine: str) -> TrialStore:
        """Open the trial file in ``directory`` to resume its sweep (adds a ``run`` line).

        Raises:
            NotASweepError: no trial file there, or one that is not a sweep's.
        """
        header, trials, runs, text, tail = cls._read(Path(directory))
        path = Path(directory) / TRIALS_FILE
        try:
            if tail:  # drop the cut line so that the next one starts on its own line
                with open(path, "r+", encoding="utf-8") as f:
                    f.truncate(len(text.encode("utf-8")) - len(tail.encode("utf-8")))
            stream = open(path, "a", encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot append to {path}: {exc}") from exc
        store = cls(path, header, trials, runs + 1, stream)
        store._write(
            {"kind": "run", "run": store.run, "created": _stamp(), "source": provenance(),
             "engine": engine, "trials_before": len(trials)}
        )  # fmt: skip
        return store

    def add(self, key: TrialKey, record: Mapping[str, Any]) -> None:
        """Append one finished trial (``record`` holds force, verdict and where it ran)."""
        controller, phase, direction, index = key
        line = {"kind": "trial", "controller": controller, "phase": phase,
                "direction": direction, "index": index, "run": self.run, **record}  # fmt: skip
        self.trials.setdefault(key, line)
        self._write(line)

    def _write(self, doc: Mapping[str, Any]) -> None:
        if self._stream is None:
            raise ConfigError(f"{self.path} is closed")
        self._stream.write(json.dumps(doc, separators=(",", ":")) + "\n")
        self._stream.flush()

    def close(self) -> None:
        """Close the file. Idempotent."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def __enter__(self) -> TrialStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
