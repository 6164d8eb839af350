"""apc_sweep's trial file: Ctrl-C leaves a directory that --resume finishes without running a
finished trial again, a line cut by a crash is dropped, and what is not a sweep is refused."""

from __future__ import annotations

import json
import os
import signal

import pytest
from ros_process import NodeProcess, console_script
from sweep_helpers import essence, tiny, trial_lines, wait_for

from apc_controller import sweep
from apc_controller.sweep import EngineConfig, Progress, TrialStore, run_sweep

TINY_ARGS = ["--controllers", "id,orthogonal", "--phases", "start", "--directions", "2",
             "--resolution", "2", "--recovery-time", "0.5"]  # fmt: skip
#: The interrupted sweep: long enough (16 points, ~100 trials, seconds on 2 workers) that the
#: Ctrl-C sent after its third trial always lands mid-run, however fast the trials are (with
#: 2 directions it finished first on a quiet machine: a test that measured the machine).
LONG_DIRECTIONS = tuple(45.0 * k for k in range(8))
LONG_ARGS = [*TINY_ARGS[:5], "8", *TINY_ARGS[6:]]


def test_ctrl_c_leaves_a_directory_that_resume_finishes(tmp_path, ros_env):
    expected = run_sweep(tiny(LONG_DIRECTIONS), EngineConfig(workers=0),
                         progress=Progress(mode="off"))
    out = tmp_path / "sweep"
    run = NodeProcess(
        [console_script("apc_sweep"), "--output", str(out), "--workers", "2", *LONG_ARGS,
         "--progress", "lines"],
        dict(ros_env, MPLBACKEND="Agg"), tmp_path, "apc_sweep",
    )  # fmt: skip
    with run:
        wait_for(lambda: len(trial_lines(out)) >= 3, 60, "three trials in the trial file")
        os.killpg(run.proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        wait_for(lambda: not run.alive(), 60, "apc_sweep to stop")
        output = run.output()
    assert run.proc.returncode == 130, output
    assert f"apc_sweep --resume {out}" in output
    assert "Traceback" not in output
    done = trial_lines(out)
    assert 3 <= len(done) < expected["trials"]
    assert not (out / "sweep.json").exists()

    # a crash in the middle of a line: the next run drops the cut line
    with open(out / sweep.TRIALS_FILE, "a") as f:
        f.write('{"kind":"trial","controller":"id","pha')
    assert sweep.main(["--resume", str(out), "--workers", "0", "--progress", "off"]) == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert essence(doc) == essence(expected)
    assert doc["trials"] == expected["trials"] and doc["trials_resumed"] == len(done)
    after = trial_lines(out)
    assert after[: len(done)] == done  # kept as they were
    assert len(after) == expected["trials"]  # only the missing trials ran
    keys = [(r["controller"], r["direction"], r["index"]) for r in after]
    assert len(set(keys)) == len(keys)
    assert {r["run"] for r in after[len(done) :]} == {2}
    header, _, runs = TrialStore.read(out)
    assert runs == 2 and header["settings"]["resolution"] == 2.0

    # resuming a finished sweep runs nothing and gives the same map
    assert sweep.main(["--resume", str(out), "--workers", "0", "--progress", "off"]) == 0
    assert len(trial_lines(out)) == expected["trials"]
    assert essence(json.loads((out / "sweep.json").read_text())) == essence(expected)


@pytest.mark.parametrize(
    "content", [None, "", "not json\n", '{"kind":"header","schema":"other/1"}\n']
)
def test_resume_of_something_that_is_not_a_sweep_is_a_one_line_error(tmp_path, capsys, content):
    if content is not None:
        (tmp_path / sweep.TRIALS_FILE).write_text(content)
    assert sweep.main(["--resume", str(tmp_path), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("[apc_sweep] error: --resume") and "\n" not in err, err
    assert sweep.main(["--resume", str(tmp_path / "missing")]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_a_new_sweep_does_not_overwrite_one(tmp_path, capsys):
    TrialStore.create(tmp_path, tiny().to_dict(), engine="test").close()
    before = (tmp_path / sweep.TRIALS_FILE).read_text()
    assert sweep.main(["--output", str(tmp_path), *TINY_ARGS, "--workers", "0"]) == 2
    assert f"--resume {tmp_path}" in capsys.readouterr().err
    assert (tmp_path / sweep.TRIALS_FILE).read_text() == before
    # --resume takes the map from the directory: map options are refused
    with pytest.raises(SystemExit) as exc:
        sweep.main(["--resume", str(tmp_path), "--resolution", "1"])
    assert exc.value.code == 2
