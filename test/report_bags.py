"""Bags of known content for the report's tests: a run as the nodes publish it, with chosen
losses (factory functions, like ros_process.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message

from msg_tools import cdr
from msg_tools import conversions as cv
from msg_tools.bag import BagWriter, qos_profile_dict

JOINTS = ("ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll")
MS = 1_000_000
WALL0 = 1_700_000_000_000_000_000


def write_bag(path: Path, *, first: int = 0, last: int = 1999, lose: dict | None = None,
              repeats: int = 30, push=range(500, 625), active=range(1000, 1100)) -> None:
    """A run of steps first..last on every per-step topic, as the nodes publish it (the
    encoders of msg_tools.conversions): a 2 N push on the trunk over the steps ``push``, the
    projection active over ``active``; ``lose`` = {topic: steps it does not hold}.

    ``/sim/applied_wrench`` is on change, as the sim publishes it: with the first state (and
    its repeats), stamped with the last change at or before it (a recorder started mid-run is
    served the sim's history), and on each step whose push differs from the step before."""
    lose = lose or {}
    q = np.array([0.0, 0.2, -0.4, 0.2, 0.0])
    with BagWriter(path) as w:
        latched = [qos_profile_dict(durability="transient_local", depth=1)]
        ch = {name: w.add_topic(name, typ) for name, typ in (
            ("/joint_states", "sensor_msgs/msg/JointState"),
            ("/clock", "rosgraph_msgs/msg/Clock"),
            ("/foot/wrench", "geometry_msgs/msg/WrenchStamped"),
            ("/foot/ankle_wrench", "geometry_msgs/msg/WrenchStamped"),
            ("/sim/foot_pose", "geometry_msgs/msg/PoseStamped"),
            ("/sim/applied_wrench", "geometry_msgs/msg/WrenchStamped"),
            ("/joint_commands", "sensor_msgs/msg/JointState"),
            ("/apc/zmp", "geometry_msgs/msg/PointStamped"),
            ("/apc/zmp_model", "geometry_msgs/msg/PointStamped"),
            ("/apc/active", "std_msgs/msg/Bool"),
            ("/apc/reference", "sensor_msgs/msg/JointState"))}  # fmt: skip
        poly = w.add_topic("/apc/support_polygon", "geometry_msgs/msg/PolygonStamped",
                           offered_qos_profiles=latched)  # fmt: skip
        w.write(poly, WALL0, bytes(serialize_message(cv.vertices_to_polygon(
            "sole", np.array([[-0.05, -0.05], [0.1, -0.05], [0.1, 0.05], [-0.05, 0.05]])))))
        steps = [first] * repeats + list(range(first, last + 1))
        for i, k in enumerate(steps):
            ns, wall = k * MS, WALL0 + i * 2 * MS
            tau = np.full(5, 0.1 * np.sin(k / 100))
            msgs = {
                "/joint_states": cdr.joint_state_cdr(ns, JOINTS, q + 0.001 * k * (k % 7 == 0),
                                                    np.zeros(5), tau),
                "/clock": cdr.clock_cdr(ns),
                "/foot/wrench": cdr.wrench_stamped_cdr(ns, "sole", np.array([0, 0, 9.0, 0, 0, 0])),
                "/foot/ankle_wrench": cdr.wrench_stamped_cdr(ns, "ankle", np.zeros(6)),
                "/sim/foot_pose": cdr.pose_stamped_cdr(ns, "world", np.zeros(3),
                                                      np.array([0.0, 0.0, 0.0, 1.0])),
            }  # fmt: skip
            if k == first or (k in push) != (k - 1 in push):
                since = k if k > first else max([j for j in (0, push.start, push.stop)
                                                 if j <= k], default=0)  # fmt: skip
                msgs["/sim/applied_wrench"] = cdr.wrench_stamped_cdr(
                    since * MS, "trunk" if k in push else "world",
                    np.array([2.0 if k in push else 0.0, 0, 0, 0, 0, 0]))
            if k < last:  # the controller answers every state but the last
                msgs.update({
                    "/joint_commands": cdr.joint_state_cdr(ns, JOINTS, effort=tau),
                    "/apc/zmp": cdr.point_stamped_cdr(ns, "sole", np.array([0.02, 0.0])),
                    "/apc/zmp_model": cdr.point_stamped_cdr(ns, "sole", np.array([0.02, 0.0])),
                    "/apc/active": cdr.bool_cdr(k in active),
                    "/apc/reference": cdr.joint_state_cdr(ns, JOINTS, q, np.zeros(5)),
                })  # fmt: skip
            for j, (topic, data) in enumerate(msgs.items()):
                if k not in lose.get(topic, ()):
                    w.write(ch[topic], wall + j * 1000, data)
