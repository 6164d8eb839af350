"""The package's robot and data files: the URDF and configs, in a source checkout or a ROS
install, and the robot's joint names (`ROBOT_JOINTS`)."""

from __future__ import annotations

from pathlib import Path

PACKAGE = "apc_controller"
#: The joints of the package's robot (urdf/apc_leg.urdf), in the order every per-joint array of
#: the package uses (docs/DESIGN.md): the simulator's, the controller's and the report's default.
ROBOT_JOINTS: tuple[str, ...] = ("ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll")
_SOURCE_ROOT = Path(__file__).resolve().parents[1]


def share_file(relative: str) -> Path:
    """Path of a data file such as ``urdf/apc_leg.urdf`` or ``config/sim.yaml``.

    The source tree wins (pip editable installs and tests); otherwise the file is looked up in
    the package's share directory through the ament index (colcon installs).

    Raises:
        FileNotFoundError: the file is in neither place.
    """
    candidate = _SOURCE_ROOT / relative
    if candidate.is_file():
        return candidate
    try:
        from ament_index_python.packages import get_package_share_directory

        installed = Path(get_package_share_directory(PACKAGE)) / relative
    except Exception as exc:  # ament index missing or package not registered
        raise FileNotFoundError(f"{relative}: not in {_SOURCE_ROOT} and no ament index") from exc
    if not installed.is_file():
        raise FileNotFoundError(f"{relative}: not in {_SOURCE_ROOT} nor in {installed.parent}")
    return installed


def default_urdf() -> Path:
    """The paper's one-legged robot."""
    return share_file("urdf/apc_leg.urdf")
