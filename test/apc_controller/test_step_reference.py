"""ApcController.step gives the Commands of the reference implementation, bit for bit.

``test/data/step_reference.npz`` holds states and, for six configurations (mode ``id``; ``apc``
with each ``apc.method``; ``orthogonal`` with the disturbance estimate), every field of every
Command the controller answered them with, as computed by the implementation before the step
was made faster (commit c91e453). The states are two windows of the closed loop (apc,
orthogonal): the start of the paper's squat, and the strong scenario's first push, where the
projection switches on; plus a few states far from the reference that saturate the torques or
are not finite (the safe command). Each configuration replays the states through a fresh
controller, in order (the estimate carries over from step to step).

The comparison is exact (``tobytes``: NaN patterns and the sign of zero included) on the
platform the file was written on (same numpy, Pinocchio, machine and CPU features: the BLAS
kernels numpy picks depend on them); elsewhere the floats are compared to 1e-9 and the
decisions (status, edges, saturation, projection) exactly.

Regenerate only from the reference implementation:
``PYTHONPATH=<checkout of c91e453> python test/apc_controller/test_step_reference.py --write``.
"""

from __future__ import annotations

import hashlib
import platform
import sys
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from apc_controller.controller import ApcController, Command, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.scenario import Scenario
from msg_tools.paths import share_file

REPO = Path(__file__).resolve().parents[2]
REFERENCE = REPO / "test" / "data" / "step_reference.npz"
#: (scenario, first step, steps) of the closed-loop windows.
WINDOWS = (("config/paper_squat.yaml", 0, 20), ("config/strong_pushes.yaml", 1585, 40))
VARIANTS: dict[str, dict] = {
    "id": {"mode": "id"},
    "orthogonal": {"apc_method": "orthogonal"},
    "scaled": {"apc_method": "scaled"},
    "inertia_weighted": {"apc_method": "inertia_weighted"},
    "qp": {"apc_method": "qp"},
    "orthogonal_estimate": {"apc_method": "orthogonal", "use_disturbance_estimate": True},
}
FLOAT_FIELDS = (
    "tau", "q_ref", "v_ref", "a_ref", "a_desired", "a_applied", "zmp_measured", "zmp_model",
)  # fmt: skip


def platform_key() -> str:
    """What the last bit of the results depends on besides the code."""
    from numpy._core._multiarray_umath import __cpu_features__

    features = ",".join(sorted(k for k, on in __cpu_features__.items() if on))
    text = f"{np.__version__}|{pin.__version__}|{platform.machine()}|{features}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _closed_loop_window(scenario: Scenario, first: int, steps: int) -> list[RobotState]:
    from sim_bridge.simulator import Simulator

    controller = ApcController(scenario.controller)
    states = []
    with Simulator(scenario.sim) as sim:
        obs = sim.reset()
        for push in scenario.pushes:
            sim.add_push(push)
        for k in range(first + steps):
            state = RobotState(obs.time, obs.q.copy(), obs.v.copy(), obs.foot_wrench.copy())
            if k >= first:
                states.append(state)
            obs = sim.step(controller.step(state).tau)
    return states


def _extreme_states(t0: float) -> list[RobotState]:
    """Saturating, non-finite and contact-less states (time after the windows' last)."""
    q0 = np.array([0.0, 0.2, -0.4, 0.2, 0.0])
    w = np.array([0.0, 0.0, 29.0, 0.1, -0.2, 0.0])
    rows = [
        (q0 + 0.5, np.full(5, 5.0), w),
        (q0 - 0.5, np.full(5, -5.0), w),
        (q0, np.full(5, 1e6), w),
        (np.array([np.nan, 0.2, -0.4, 0.2, 0.0]), np.zeros(5), w),
        (q0, np.array([np.inf, 0, 0, 0, 0]), w),
        (q0, np.zeros(5), np.zeros(6)),
        (q0, np.zeros(5), np.full(6, np.nan)),
        (q0 + 0.01, np.full(5, 0.1), w),
    ]
    return [RobotState(t0 + 0.001 * i, q, v, wr) for i, (q, v, wr) in enumerate(rows)]


def reference_states() -> list[list[RobotState]]:
    """The state sequences of the fixture: each window, then the extreme states."""
    out = []
    for name, first, steps in WINDOWS:
        out.append(_closed_loop_window(Scenario.from_file(share_file(name)), first, steps))
    out.append(_extreme_states(out[-1][-1].time + 0.001))
    return out


def _configs() -> dict[str, ControllerConfig]:
    base = ControllerConfig()
    return {name: replace(base, **changes) for name, changes in VARIANTS.items()}


def run(sequences: list[list[RobotState]]) -> dict[str, list[Command]]:
    out = {}
    for name, config in _configs().items():
        cmds = []
        for states in sequences:
            controller = ApcController(config)
            cmds.extend(controller.step(s) for s in states)
        out[name] = cmds
    return out


def _pack_states(sequences: list[list[RobotState]]) -> dict[str, np.ndarray]:
    flat = [s for states in sequences for s in states]
    return {
        "lengths": np.array([len(states) for states in sequences]),
        "time": np.array([s.time for s in flat]),
        "q": np.array([s.q for s in flat]),
        "v": np.array([s.v for s in flat]),
        "foot_wrench": np.array([s.foot_wrench for s in flat]),
    }


def _unpack_states(data: np.lib.npyio.NpzFile) -> list[list[RobotState]]:
    out, k = [], 0
    for length in data["lengths"]:
        out.append([
            RobotState(float(data["time"][i]), data["q"][i].copy(), data["v"][i].copy(),
                       data["foot_wrench"][i].copy())
            for i in range(k, k + int(length))
        ])  # fmt: skip
        k += int(length)
    return out


def _pack_commands(name: str, cmds: list[Command]) -> dict[str, np.ndarray]:
    out = {f"{name}/{f}": np.array([getattr(c, f) for c in cmds]) for f in FLOAT_FIELDS}
    out[f"{name}/time"] = np.array([c.time for c in cmds])
    out[f"{name}/saturated"] = np.array([c.saturated for c in cmds])
    out[f"{name}/projection_active"] = np.array([c.projection_active for c in cmds])
    out[f"{name}/status"] = np.array([c.status for c in cmds])
    out[f"{name}/violated_edges"] = np.array([",".join(map(str, c.violated_edges)) for c in cmds])
    estimates = [c.disturbance_estimate for c in cmds]
    out[f"{name}/has_estimate"] = np.array([e is not None for e in estimates])
    out[f"{name}/disturbance_estimate"] = np.array(
        [np.full(6, np.nan) if e is None else e for e in estimates]
    )
    return out


def write(path: Path = REFERENCE) -> None:
    sequences = reference_states()
    arrays = _pack_states(sequences)
    for name, cmds in run(sequences).items():
        arrays.update(_pack_commands(name, cmds))
    arrays["platform"] = np.array(platform_key())
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(REFERENCE) as data:
        return {key: data[key] for key in data.files} | {"states": _unpack_states(data)}


def test_every_field_of_every_command_is_the_reference(reference) -> None:
    exact = str(reference["platform"]) == platform_key()
    got = run(reference["states"])
    assert set(got) == set(VARIANTS)
    assert {f.name for f in fields(Command)} == set(FLOAT_FIELDS) | {
        "time",
        "saturated",
        "projection_active",
        "status",
        "violated_edges",
        "disturbance_estimate",
    }  # a new field must be added to the fixture
    for name, cmds in got.items():
        new = _pack_commands(name, cmds)
        for key, value in new.items():
            ref = reference[key]
            assert value.shape == ref.shape and value.dtype == ref.dtype, key
            if exact or value.dtype.kind != "f":
                assert value.tobytes() == ref.tobytes(), f"{key}: {_first_difference(value, ref)}"
            else:
                np.testing.assert_allclose(value, ref, rtol=1e-9, atol=1e-12, err_msg=key)


def _first_difference(value: np.ndarray, ref: np.ndarray) -> str:
    for k, (a, b) in enumerate(zip(value, ref, strict=True)):
        if np.asarray(a).tobytes() != np.asarray(b).tobytes():
            return f"first difference at state {k}: {a!r} != {b!r}"
    return "same rows, different layout"


def test_the_reference_covers_the_branches(reference) -> None:
    status = reference["orthogonal/status"]
    assert {"ok", "projected"} <= set(status)
    assert any(s.startswith("fallback:") for s in status)
    assert reference["orthogonal/saturated"].any()
    answered = ~np.char.startswith(reference["orthogonal_estimate/status"], "fallback:")
    np.testing.assert_array_equal(reference["orthogonal_estimate/has_estimate"], answered)
    assert not reference["orthogonal/has_estimate"].any()
    assert {"projected", "projected:qp:infeasible"} <= set(reference["qp/status"])


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        write()
        import apc_controller.controller as implementation

        print(
            f"wrote {REFERENCE} ({REFERENCE.stat().st_size} bytes), platform {platform_key()}, "
            f"from {implementation.__file__}"
        )
    else:
        print(__doc__)
