"""Every executable's ``--help``, and the nodes' start-up and run-time parameter handling.

Real processes: ``--help`` must answer without rclpy ever being initialised (no log file in the
process's ROS_LOG_DIR), bad parameters must give one line on stderr and exit code 2, and whole
numbers must be accepted for double parameters at start-up and through the SetParameters
service (what ``ros2 param set /disturbance push.duration 1`` sends).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
import yaml
from ros_process import NodeProcess, TopicProbe, console_script

from msg_tools.params import flatten_params

REPO = Path(__file__).resolve().parents[1]

HELP_ARGS = (["--help"], ["-h"], ["--ros-args", "--help"])


def console_scripts() -> list[str]:
    """The console scripts of setup.py (so a new one is covered without editing this test)."""
    text = (REPO / "setup.py").read_text()
    return re.findall(r'"(\w+) = [\w.]+:main"', text)


def node_specs() -> dict[str, list]:
    """The declared specs of each node executable, as its --help must list them."""
    from apc_controller.controller_node import all_specs
    from sim_bridge.disturbance_node import SPECS
    from sim_bridge.sim_settings import sim_param_specs

    return {
        "apc_sim": sim_param_specs(),
        "apc_controller": all_specs(),
        "apc_disturbance": list(SPECS),
    }


def run(args: list[str], env: dict[str, str], timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_console_scripts_are_found() -> None:
    assert {"apc_sim", "apc_controller", "apc_disturbance", "apc_record"} <= set(
        console_scripts()
    )


@pytest.mark.parametrize("args", HELP_ARGS, ids=" ".join)
def test_every_executable_answers_help_without_starting_rclpy(ros_env, tmp_path, args) -> None:
    specs = node_specs()
    procs = {}
    for name in console_scripts():
        log_dir = tmp_path / f"log_{name}"
        log_dir.mkdir()
        env = dict(ros_env, ROS_LOG_DIR=str(log_dir))
        procs[name] = subprocess.Popen(
            [console_script(name), *args], env=env, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True,
        )
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, (name, out, err)
        assert "usage:" in out, (name, out)
        assert "Traceback" not in err, (name, err)
        assert not any((tmp_path / f"log_{name}").iterdir()), f"{name}: rclpy was initialised"
        for spec in specs.get(name, []):
            start = f"  {spec.name} ({spec.type_name()}) default: "
            lines = [line for line in out.splitlines() if line.startswith(start)]
            assert len(lines) == 1, (name, start, out)
            if spec.range is not None:
                assert "range: [" in lines[0], lines[0]
            assert spec.description.split()[0] in out, (name, spec.description)


BAD = {
    # executable: [(arguments, words the one line must contain)]
    "apc_sim": [
        (["-p", "gravity:=foo"], ["gravity", "'foo'", "accepted: a number"]),
        (["-p", "gravty:=1.0"], ["unknown parameter(s) gravty", "valid:", "gravity"]),
        (["-p", "gravity:=1000.0"], ["gravity=1000.0", "[0, 100]"]),
        (["-p", "initial_positions:=[0.0, 0.1]"], ["initial_positions has 2 values"]),
    ],
    "apc_controller": [
        (["-p", "support_margin:=foo"], ["support_margin='foo'", "accepted: a number"]),
        (["-p", "kp:=[true, false]"], ["kp=[True, False]", "accepted: a list of numbers"]),
        (["-p", "gain:=1.0"], ["unknown parameter(s) gain", "valid:", "apc.method", "kp"]),
        (["-p", "apc.method:=newton"], ["apc.method='newton'", "orthogonal"]),
        (["-p", "kd:=[-1.0, 0.0, 0.0, 0.0, 0.0]"], ["kd[0]=-1.0", "[0, inf]"]),
        (["-p", "balance.method:=newton"], ["balance.method='newton'", "none", "mpc"]),
    ],
    "apc_disturbance": [
        (["-p", "push.duration:=foo"], ["push.duration='foo'", "accepted: a number"]),
        (["-p", "push.durat:=1.0"], ["unknown parameter(s) push.durat", "valid:", "push.duration"]),
        (["-p", "push.duration:=-1.0"], ["push.duration=-1.0", "[1e-06, 3600]"]),
        (["-p", "schedule.names:=[a]", "-p", "schedule.a.start:=x"],
         ["schedule.a.start='x'", "accepted: a number"]),
    ],
}


@pytest.mark.parametrize("executable", sorted(BAD))
def test_bad_parameters_give_one_line_and_exit_code_2(ros_env, executable) -> None:
    procs = [
        (args, words, subprocess.Popen(
            [console_script(executable), "--ros-args", *args], env=ros_env,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        for args, words in BAD[executable]
    ]
    for args, words, proc in procs:
        out, err = proc.communicate(timeout=60)
        lines = [line for line in err.splitlines() if line.strip()]
        assert proc.returncode == 2, (args, out, err)
        assert len(lines) == 1, (args, err)
        assert "Traceback" not in err + out
        assert lines[0].startswith(f"{executable}: invalid parameters: "), lines
        for word in words:
            assert word in lines[0], (args, word, lines[0])
    # The parameter is named as declared, never as the config field.
    assert all("apc_method" not in w for _, ws in BAD["apc_controller"] for w in ws)


@pytest.mark.parametrize("executable", sorted(BAD))
def test_an_unknown_ros_argument_gives_one_line_and_exit_code_2(ros_env, executable) -> None:
    result = run([console_script(executable), "--ros-args", "--frobnicate"], ros_env)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, result.stderr
    assert lines == [f"{executable}: invalid command line: unknown ROS argument(s) "
                     "['--frobnicate']"], result.stderr


def _get(probe: TopicProbe, node: str, names: list[str]) -> list:
    from rcl_interfaces.srv import GetParameters

    response = probe.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(
        names=names), timeout=20.0)
    assert response is not None, f"/{node}/get_parameters did not answer"
    return list(response.values)


def _set(probe: TopicProbe, node: str, **values: object) -> list:
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    request = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    response = probe.call(SetParameters, f"/{node}/set_parameters", request, timeout=20.0)
    assert response is not None, f"/{node}/set_parameters did not answer"
    return list(response.results)


def test_whole_numbers_are_accepted_for_doubles_at_start_up_and_at_run_time(
    ros_env, domain_id, tmp_path
) -> None:
    from rcl_interfaces.msg import ParameterType

    double, doubles = ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_DOUBLE_ARRAY
    params_file = tmp_path / "sim.yaml"
    params_file.write_text("sim:\n  ros__parameters:\n    gravity: 10\n")
    with (
        NodeProcess([console_script("apc_sim"), "--ros-args", "--params-file", str(params_file),
                     "-p", "start_paused:=true", "-p", "command_timeout:=2"],
                    ros_env, tmp_path, "sim") as sim,
        NodeProcess([console_script("apc_controller"), "--ros-args", "-p", "kp:=50",
                     "-p", "kd:=[20, 20, 20, 20, 20]", "-p", "support_margin:=0"],
                    ros_env, tmp_path, "controller") as controller,
        NodeProcess([console_script("apc_disturbance"), "--ros-args", "-p", "push.duration:=1",
                     "-p", "schedule.names:=[a]", "-p", "schedule.a.link:=trunk",
                     "-p", "schedule.a.force:=[2, 0, 0]", "-p", "schedule.a.start:=5"],
                    ros_env, tmp_path, "disturbance") as disturbance,
        TopicProbe(domain_id) as probe,
    ):
        # Start-up: declared as doubles, with the values given.
        gravity, timeout = _get(probe, "sim", ["gravity", "command_timeout"])
        assert (gravity.type, gravity.double_value) == (double, 10.0), sim.output()
        assert (timeout.type, timeout.double_value) == (double, 2.0)
        kp, kd, margin = _get(probe, "apc_controller", ["kp", "kd", "support_margin"])
        assert (kp.type, list(kp.double_array_value)) == (doubles, [50.0] * 5), controller.output()
        assert (kd.type, list(kd.double_array_value)) == (doubles, [20.0] * 5)
        assert (margin.type, margin.double_value) == (double, 0.0)
        duration, start, force = _get(
            probe, "disturbance", ["push.duration", "schedule.a.start", "schedule.a.force"])
        assert (duration.type, duration.double_value) == (double, 1.0), disturbance.output()
        assert (start.type, start.double_value) == (double, 5.0)
        assert list(force.double_array_value) == [2.0, 0.0, 0.0]

        # Run time: INTEGER values (as `ros2 param set` sends them) for double parameters.
        results = _set(probe, "disturbance", **{"push.duration": 2, "max_force": 20})
        assert all(r.successful for r in results), [r.reason for r in results]
        duration, max_force = _get(probe, "disturbance", ["push.duration", "max_force"])
        assert (duration.type, duration.double_value) == (double, 2.0)
        assert (max_force.type, max_force.double_value) == (double, 20.0)
        results = _set(probe, "apc_controller", kp=[40, 40, 40, 40, 40], kd=10, fall_damping=0)
        assert all(r.successful for r in results), [r.reason for r in results]
        kp, kd, damping = _get(probe, "apc_controller", ["kp", "kd", "fall_damping"])
        assert list(kp.double_array_value) == [40.0] * 5
        assert list(kd.double_array_value) == [10.0] * 5
        assert (damping.type, damping.double_value) == (double, 0.0)
        results = _set(probe, "sim", gravity=9, damping=1)
        assert all(r.successful for r in results), [r.reason for r in results]
        gravity, damping = _get(probe, "sim", ["gravity", "damping"])
        assert (gravity.type, gravity.double_value) == (double, 9.0)
        assert (damping.type, damping.double_value) == (double, 1.0)
        # Still refused: a value out of range, and a string for a double.
        assert not _set(probe, "disturbance", **{"push.duration": -1})[0].successful
        assert not _set(probe, "sim", gravity="heavy")[0].successful
        for proc in (sim, controller, disturbance):
            assert proc.alive(), proc.output()


# -- the README's parameter table against the files and the declared specs ----------------------


def readme_parameter_rows() -> dict[str, tuple[str, list[str], list[str]]]:
    """``{file: (node, names in the file, names declared only)}`` from the README table."""
    text = (REPO / "README.md").read_text()
    section = text[text.index("### Parameters"):]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("`config/"):
            names = [re.findall(r"`([\w.*]+)`", cell) for cell in cells[2:]]
            rows[cells[0].strip("`")] = (cells[1].strip("`"), names[0], names[1])
        elif rows and not line.startswith("|"):
            break
    return rows


def _matches(name: str, names: set[str]) -> bool:
    if name.endswith(".*"):
        return any(n.startswith(name[:-1]) for n in names)
    return name in names


def test_the_readme_parameter_table_matches_the_files_and_the_specs() -> None:
    rows = readme_parameter_rows()
    section_of = {"sim": "sim", "apc_controller": "apc_controller", "disturbance": "disturbance"}
    executable_of = {"sim": "apc_sim", "apc_controller": "apc_controller",
                     "disturbance": "apc_disturbance"}
    specs = node_specs()
    single = {f: row for f, row in rows.items() if row[0] in section_of}
    assert {"config/sim.yaml", "config/controller.yaml", "config/disturbance.yaml"} <= set(single)
    for path, (node, in_file, declared_only) in single.items():
        doc = yaml.safe_load((REPO / path).read_text())
        file_names = set(flatten_params(doc[section_of[node]]["ros__parameters"]))
        declared = {s.name for s in specs[executable_of[node]]}
        assert in_file, path
        for name in in_file:
            assert _matches(name, file_names), f"README lists {name} for {path}, not in it"
            assert _matches(name, declared), f"README lists {name}, {node} does not declare it"
        for name in declared_only:
            assert not _matches(name, file_names), f"{name} is in {path}: list it there"
            assert _matches(name, declared), f"README lists {name}, {node} does not declare it"
