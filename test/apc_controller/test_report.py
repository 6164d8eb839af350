"""apc_report on synthetic bags with known content: every metric equals its known value, every
figure is written, bad input fails with a clear message and no traceback."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from apc_controller import report
from msg_tools.bag import BagWriter, qos_profile_dict
from msg_tools.paths import default_urdf

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
JOINTS = ["ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll"]
DT_NS = 1_000_000
N = 3000  # 3 s at 1 kHz
WALL0 = 1_700_000_000_000_000_000
WALL_PER_STEP = 2_000_000  # the run goes at half real time: RTF 0.5
POLYGON = [(-0.05, -0.05), (0.1, -0.05), (0.1, 0.05), (-0.05, 0.05)]


def ser(msg, typename: str) -> bytes:
    return bytes(STORE.serialize_cdr(msg, typename))


def header(k: int, frame: str = ""):
    sec, nsec = divmod(k * DT_NS, 1_000_000_000)
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame
    )


def joint_state(k: int, names, position=(), velocity=(), effort=()) -> bytes:
    msg = T["sensor_msgs/msg/JointState"](
        header=header(k),
        name=list(names),
        position=np.ascontiguousarray(position, dtype=float),
        velocity=np.asarray(velocity, dtype=float),
        effort=np.asarray(effort, dtype=float),
    )
    return ser(msg, "sensor_msgs/msg/JointState")


def point(k: int, x: float, y: float) -> bytes:
    msg = T["geometry_msgs/msg/PointStamped"](
        header=header(k, "sole"), point=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
    )
    return ser(msg, "geometry_msgs/msg/PointStamped")


def pose(k: int, tilt_rad: float) -> bytes:
    P = T["geometry_msgs/msg/Pose"]
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=header(k, "world"),
        pose=P(
            position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=math.sin(tilt_rad / 2), y=0.0, z=0.0, w=math.cos(tilt_rad / 2)
            ),
        ),
    )
    return ser(msg, "geometry_msgs/msg/PoseStamped")


def wrench(k: int, frame: str, force) -> bytes:
    V = T["geometry_msgs/msg/Vector3"]
    msg = T["geometry_msgs/msg/WrenchStamped"](
        header=header(k, frame),
        wrench=T["geometry_msgs/msg/Wrench"](force=V(*map(float, force)), torque=V(0.0, 0.0, 0.0)),
    )
    return ser(msg, "geometry_msgs/msg/WrenchStamped")


def diagnostics(k: int, fallen: str, fall_time: str = "") -> bytes:
    KV = T["diagnostic_msgs/msg/KeyValue"]
    status = T["diagnostic_msgs/msg/DiagnosticStatus"](
        level=0 if fallen.lower() == "false" else 2,
        name="sim: simulator",
        message="running",
        hardware_id="apc_leg",
        values=[
            KV(key="steps", value=str(k)),
            KV(key="fallen", value=fallen),
            KV(key="fall_time [s]", value=fall_time),
        ],  # fmt: skip
    )
    msg = T["diagnostic_msgs/msg/DiagnosticArray"](header=header(k), status=[status])
    return ser(msg, "diagnostic_msgs/msg/DiagnosticArray")


def polygon_msg() -> bytes:
    P32 = T["geometry_msgs/msg/Point32"]
    msg = T["geometry_msgs/msg/PolygonStamped"](
        header=header(0, "sole"),
        polygon=T["geometry_msgs/msg/Polygon"](points=[P32(x=x, y=y, z=0.0) for x, y in POLYGON]),
    )
    return ser(msg, "geometry_msgs/msg/PolygonStamped")


def bool_msg(value: bool) -> bytes:
    return ser(T["std_msgs/msg/Bool"](data=value), "std_msgs/msg/Bool")


def string_msg(text: str) -> bytes:
    return ser(T["std_msgs/msg/String"](data=text), "std_msgs/msg/String")


# ---------------------------------------------------------------------------- the known run

t = np.arange(N) * 1e-3
Q_REF = np.stack([0.1 * (j + 1) * np.sin(2 * np.pi * t / 3.0) for j in range(5)], axis=1)
ERR = np.zeros((N, 5))
ERR[:, 2] = 0.05 * np.clip(1 - np.abs(np.arange(N) - 1200) / 50, 0, None)  # knee: 0.05 at 1.2 s
ERR[:, 3] = -0.02 * np.clip(1 - np.abs(np.arange(N) - 2000) / 30, 0, None)  # hip_pitch
Q = Q_REF + ERR
NO_REFERENCE = range(100, 110)  # steps whose reference is missing: 2990 pairs
TAU = np.stack([np.sin(2 * np.pi * t / 3.0 + j) for j in range(5)], axis=1)  # |tau| <= 1
TAU[2000:2100, 2] = 2.0  # knee at the +2 N·m limit for 100 steps
TAU[2100:2110, 4] = -2.0  # hip_roll at -2 N·m for 10 steps
ZMP = np.tile([0.02, 0.0], (N, 1))
ZMP[1500:1650, 0] = 0.15  # outside (x > 0.1) for 150 steps: inside fraction 0.95
ZMP[1700, 0] = 0.1  # on the edge: inside
ZMP[1800, 1] = -0.05  # on the edge: inside
ACTIVE = np.zeros(N, dtype=bool)
ACTIVE[1500:1600] = True  # 1.5 .. 1.6 s
ACTIVE[2500:2510] = True  # 2.5 .. 2.51 s
TILT = np.zeros(N)
TILT[1500:1600] = np.radians(5.0) * (1 - np.abs(np.arange(100) - 50) / 50)  # 5 deg at 1.55 s
PUSHES = [  # (start step, steps, link, force)
    (1000, 125, "trunk", (2.0, 0.0, 0.0)),
    (2200, 50, "waist", (0.0, -3.0, 0.0)),
]


def applied(k: int) -> tuple[str, tuple[float, float, float]]:
    for start, steps, link, force in PUSHES:
        if start <= k < start + steps:
            return link, force
    return "world", (0.0, 0.0, 0.0)


def write_run(
    path: Path,
    *,
    tilt=TILT,
    fallen: str = "false",
    fall_time: str = "",
    fall_step: int | None = None,
    sim_fall_topic: bool = True,
    diagnostics_on: bool = True,
    keep_metadata: bool = True,
    steps: int = N,
) -> None:
    """The synthetic run (its first ``steps``), published as the sim and controller do (log
    times at RTF 0.5): ``/sim/fall`` once at ``fall_step`` (None: the topic, no message;
    ``sim_fall_topic`` False: no such topic); /diagnostics once a second saying ``fallen``."""
    latched = [qos_profile_dict(durability="transient_local", depth=1)]
    with BagWriter(path) as w:
        ch = {
            name: w.add_topic(name, typ, offered_qos_profiles=latched if latch else ())
            for name, typ, latch in [
                ("/joint_states", "sensor_msgs/msg/JointState", False),
                ("/apc/reference", "sensor_msgs/msg/JointState", False),
                ("/joint_commands", "sensor_msgs/msg/JointState", False),
                ("/apc/zmp", "geometry_msgs/msg/PointStamped", False),
                ("/apc/zmp_model", "geometry_msgs/msg/PointStamped", False),
                ("/apc/active", "std_msgs/msg/Bool", False),
                ("/apc/support_polygon", "geometry_msgs/msg/PolygonStamped", True),
                ("/sim/foot_pose", "geometry_msgs/msg/PoseStamped", False),
                ("/sim/applied_wrench", "geometry_msgs/msg/WrenchStamped", False),
                ("/robot_description", "std_msgs/msg/String", True),
                ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", False),
                *([("/sim/fall", "std_msgs/msg/Header", True)] if sim_fall_topic else []),
            ]
        }
        w.write(ch["/robot_description"], WALL0 - 10**8, string_msg(default_urdf().read_text()))
        w.write(ch["/apc/support_polygon"], WALL0 - 10**8, polygon_msg())
        # the sim re-sends state 0 until the controller answers (0.3 s of waiting here)
        reversed_joints = JOINTS[::-1]  # names in another order: must be reordered by name
        for repeat in range(3):
            w.write(ch["/joint_states"], WALL0 - (3 - repeat) * 10**8,
                    joint_state(0, JOINTS, Q[0], np.zeros(5), TAU[0]))  # fmt: skip
        for k in range(steps):
            wall = WALL0 + k * WALL_PER_STEP
            w.write(ch["/joint_states"], wall, joint_state(k, JOINTS, Q[k], np.zeros(5), TAU[k]))
            link, force = applied(k)
            w.write(ch["/sim/applied_wrench"], wall + 1000, wrench(k, link, force))
            w.write(ch["/sim/foot_pose"], wall + 2000, pose(k, tilt[k]))
            # the controller's answer, 100 us later: command, ZMPs, active, reference
            c = wall + 100_000
            w.write(ch["/joint_commands"], c, joint_state(k, JOINTS, effort=TAU[k]))
            w.write(ch["/apc/zmp"], c + 5000, point(k, *ZMP[k]))
            w.write(ch["/apc/zmp_model"], c + 10000, point(k, *(ZMP[k] * 0.9)))
            w.write(ch["/apc/active"], c + 15000, bool_msg(bool(ACTIVE[k])))
            if k not in NO_REFERENCE:
                ref = Q_REF[k][::-1]
                w.write(ch["/apc/reference"], c + 20000,
                        joint_state(k, reversed_joints, ref, np.zeros(5)))  # fmt: skip
            if k == fall_step:
                fall = ser(header(k, "world"), "std_msgs/msg/Header")
                w.write(ch["/sim/fall"], wall + 3000, fall)
            if diagnostics_on and k % 1000 == 999:
                w.write(ch["/diagnostics"], wall + 500_000, diagnostics(k, fallen, fall_time))
    if not keep_metadata:
        (path / "metadata.yaml").unlink()


def expected_rms() -> float:
    paired = np.ones(N, dtype=bool)
    paired[list(NO_REFERENCE)] = False
    return math.sqrt(float(np.mean(ERR[paired] ** 2)))


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    write_run(root / "bag")
    metrics = report.write_report(root / "bag", echo=False)  # default output: the bag's folder
    return root, metrics


def test_every_metric_equals_its_known_value(reported):
    root, m = reported
    assert json.loads((root / "metrics.json").read_text()) == m
    assert m["duration_s"] == pytest.approx(2.999, abs=1e-9)
    assert m["steps"] == N
    assert m["dt_s"] == pytest.approx(0.001)
    assert m["fell"] is False and m["fall_time_s"] is None
    assert m["max_tracking_error_rad"] == pytest.approx(0.05, abs=1e-12)
    assert m["max_tracking_error_joint"] == "knee"
    assert m["max_tracking_error_time_s"] == pytest.approx(1.2, abs=1e-9)
    assert m["max_tracking_error_per_joint_rad"]["hip_pitch"] == pytest.approx(0.02, abs=1e-12)
    assert m["rms_tracking_error_rad"] == pytest.approx(expected_rms(), abs=1e-9)
    assert m["tracking_pairs"] == N - len(NO_REFERENCE)
    assert m["zmp_inside_fraction"] == pytest.approx(1 - 150 / N, abs=1e-9)
    assert m["apc_active_fraction"] == pytest.approx(110 / N, abs=1e-9)
    assert m["apc_activations"] == [
        [pytest.approx(1.5), pytest.approx(1.6)],
        [pytest.approx(2.5), pytest.approx(2.51)],
    ]
    assert m["max_abs_torque_nm"] == pytest.approx(2.0)
    assert m["saturated_fraction"] == pytest.approx(110 / N, abs=1e-9)
    assert m["effort_limit_source"] == "urdf" and m["effort_limits_nm"] == [2.0] * 5
    assert m["max_foot_tilt_deg"] == pytest.approx(5.0, abs=1e-6)
    assert m["pushes"] == [
        {"start_s": pytest.approx(1.0), "duration_s": pytest.approx(0.125), "link": "trunk",
         "force": [2.0, 0.0, 0.0]},
        {"start_s": pytest.approx(2.2), "duration_s": pytest.approx(0.05), "link": "waist",
         "force": [0.0, -3.0, 0.0]},
    ]  # fmt: skip
    assert m["real_time_factor"] == pytest.approx(0.5, rel=1e-9)
    assert m["topics"]["/joint_states"] == N + 3
    assert any("/apc/reference" in note for note in m["notes"])  # the 10 unpaired states


def test_every_figure_is_a_real_png(reported):
    root, m = reported
    assert m["figures"] == list(report.FIGURES)
    for name in report.FIGURES:
        data = (root / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert len(data) > 30_000, name  # axes, lines and text, not an empty canvas
    assert (root / report.RUN_FILE).is_file()


def test_fall_from_the_sims_fall_topic_and_from_foot_tilt(tmp_path):
    write_run(tmp_path / "sim", fall_step=2345, fallen="true", fall_time="2.345", steps=2400)
    m = report.write_report(tmp_path / "sim", tmp_path / "sim_out", figures=False, echo=False)
    assert m["fell"] is True and m["fall_time_s"] == pytest.approx(2.345)
    assert m["fall_source"] == "sim"

    # /diagnostics are for a person: a 'fallen' there, without a /sim/fall, is not read.
    write_run(tmp_path / "diag", fallen="true", fall_time="2.345", steps=2400)
    m = report.write_report(tmp_path / "diag", tmp_path / "diag_out", figures=False, echo=False)
    assert m["fell"] is False and m["fall_source"] is None

    tilt = TILT.copy()
    tilt[2000:] = np.radians(20.0)  # beyond the 15 deg threshold from 2.0 s on
    write_run(tmp_path / "tilt", tilt=tilt, sim_fall_topic=False, steps=2100)
    m = report.write_report(tmp_path / "tilt", tmp_path / "tilt_out", figures=False, echo=False)
    assert m["fell"] is True and m["fall_time_s"] == pytest.approx(2.0)
    assert m["fall_source"] == "foot_tilt"
    assert any("/sim/fall" in note for note in m["notes"])
    m = report.write_report(tmp_path / "tilt", tmp_path / "tilt_out2", figures=False, echo=False,
                            fall_tilt_deg=25.0)  # fmt: skip
    assert m["fell"] is False


def test_a_bag_left_by_a_killed_recorder_is_reported(tmp_path):
    write_run(tmp_path / "bag", keep_metadata=False, steps=1700)
    m = report.write_report(tmp_path / "bag", tmp_path / "out", figures=False, echo=False)
    assert m["steps"] == 1700 and m["zmp_inside_fraction"] == pytest.approx(1 - 150 / 1700)
    assert any("metadata.yaml" in note for note in m["notes"])


def test_missing_optional_topics_give_null_metrics_with_notes(tmp_path):
    with BagWriter(tmp_path / "bag") as w:
        ch = w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for k in range(100):
            w.write(ch, WALL0 + k * DT_NS, joint_state(k, JOINTS, Q[k], np.zeros(5)))
    m = report.write_report(tmp_path / "bag", tmp_path / "out", echo=False)
    assert m["steps"] == 100 and m["real_time_factor"] == pytest.approx(1.0)
    for key in ("max_tracking_error_rad", "zmp_inside_fraction", "apc_active_fraction",
                "apc_activations", "max_abs_torque_nm", "saturated_fraction",
                "max_foot_tilt_deg", "pushes", "fall_time_s"):  # fmt: skip
        assert m[key] is None, key
    assert m["fell"] is False
    text = " ".join(m["notes"])
    for topic in ("/apc/reference", "/apc/zmp", "/apc/active", "/joint_commands",
                  "/sim/foot_pose", "/sim/applied_wrench"):  # fmt: skip
        assert topic in text, topic
    for name in report.FIGURES:  # figures still drawn, with what there is
        assert (tmp_path / "out" / name).is_file()


def test_compare_runs_writes_overlay_and_tables(reported, tmp_path):
    root, _ = reported
    tilt = TILT.copy()
    tilt[2000:] = np.radians(20.0)
    write_run(tmp_path / "id" / "bag", tilt=tilt, steps=2100)
    result = report.compare_runs({"id": tmp_path / "id", "apc": root}, tmp_path / "cmp")
    assert set(result["runs"]) == {"id", "apc"}
    assert result["runs"]["id"]["fell"] is True and result["runs"]["apc"]["fell"] is False
    png = (tmp_path / "cmp" / "compare_overlay.png").read_bytes()
    assert png[:4] == b"\x89PNG" and len(png) > 30_000
    table = (tmp_path / "cmp" / "compare_metrics.md").read_text()
    assert table.startswith("| metric | id | apc |")
    assert "| fell | yes | no |" in table
    saved = json.loads((tmp_path / "cmp" / "compare_metrics.json").read_text())
    assert saved["table"]["fell"] == {"id": True, "apc": False}


def run_cli(*args: str) -> subprocess.CompletedProcess:
    code = "import sys; from apc_controller.report import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=120)  # fmt: skip


def test_cli_writes_the_report_and_a_summary(reported, tmp_path):
    root, _ = reported
    result = run_cli(str(root / "bag"), "-o", str(tmp_path / "out"), "--effort-limit", "1.0",
                     "--no-figures")  # fmt: skip
    # the run has no /apc/reference for 10 steps: reported, and the exit code says incomplete
    assert result.returncode == report.EXIT_INCOMPLETE, result.stderr
    assert "/apc/reference misses 10 steps (steps 100..109" in result.stderr
    assert "Traceback" not in result.stderr
    assert "max 0.0500 rad (knee, t = 1.200 s)" in result.stdout
    assert "pushes: 2" in result.stdout
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["effort_limit_source"] == "--effort-limit"
    assert m["saturated_fraction"] == pytest.approx(
        float(np.mean((np.abs(TAU) >= 1.0 - 1e-6).any(axis=1)))
    )


@pytest.mark.parametrize("kind", ["text_file", "empty_dir", "missing", "no_joint_states"])
def test_bad_input_exits_non_zero_with_a_clear_message(tmp_path, kind):
    target = tmp_path / "input"
    expected = {
        "text_file": "is not a bag",
        "empty_dir": "is not a bag",
        "missing": "does not exist",
        "no_joint_states": "has no /joint_states messages",
    }[kind]
    if kind == "text_file":
        target.write_text("not a bag\n")
    elif kind == "empty_dir":
        target.mkdir()
    elif kind == "no_joint_states":
        with BagWriter(target) as w:
            w.write(w.add_topic("/apc/active", "std_msgs/msg/Bool"), WALL0, bool_msg(True))
    result = run_cli(str(target), "-o", str(tmp_path / "out"))
    assert result.returncode == 2
    assert expected in result.stderr
    assert "Traceback" not in result.stderr


def test_report_does_not_import_rclpy():
    code = "import sys, apc_controller.report; assert 'rclpy' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_bag_decoders_agree_with_rosbags():
    """The 1 kHz types decode with msg_tools.conversions; what rosbags decodes (the fallback,
    e.g. for big-endian CDR) gives the same records."""
    from apc_controller.report import bag

    cases = {
        "sensor_msgs/msg/JointState": joint_state(7, ["a", "bc", "def", "ghij", "k"],
                                                  [1.5, -2, 3, 4, 5], [], [0.1] * 5),
        "geometry_msgs/msg/PointStamped": point(1234567, 0.125, -0.25),
        "geometry_msgs/msg/PoseStamped": pose(42, 0.3),
        "geometry_msgs/msg/WrenchStamped": wrench(3, "trunk,waist", (1.0, -2.0, 3.5)),
        "std_msgs/msg/Bool": bool_msg(True),
        "rosgraph_msgs/msg/Clock": ser(
            T["rosgraph_msgs/msg/Clock"](clock=T["builtin_interfaces/msg/Time"](sec=12,
                                                                             nanosec=345)),
            "rosgraph_msgs/msg/Clock"),
    }  # fmt: skip
    for typename, data in cases.items():
        fast, slow = bag._RECORDS[typename]
        got, ref = fast(data), slow(STORE.deserialize_cdr(data, typename))
        if isinstance(ref, tuple):
            assert len(got) == len(ref), typename
            for a, b in zip(got, ref, strict=True):
                if isinstance(b, np.ndarray):
                    np.testing.assert_array_equal(a, b)
                else:
                    assert a == b, typename
        else:
            assert got == ref, typename
    assert bag._RECORDS["std_msgs/msg/Bool"][0](cases["std_msgs/msg/Bool"]) is True
    assert bag._RECORDS["rosgraph_msgs/msg/Clock"][0](cases["rosgraph_msgs/msg/Clock"]) == (
        12_000_000_345)
