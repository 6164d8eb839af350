"""``apc_push``: push the simulated robot once, without the ``ros2`` CLI.

Sets the ``push.*`` parameters of the disturbance node in one SetParametersAtomically call
(``/disturbance/set_parameters_atomically``: all or nothing, the reason if refused), then calls
``/disturbance/push`` (std_srvs/Trigger) and prints the response::

    apc_push --link trunk --force 2 0 0 --duration 0.125
    apc_push --link waist --force 0 2 0 --duration 0.125 --offset 0 0 0.02 --delay 1.5

Exit codes: 0 pushed; 1 refused (the reason is printed); 2 bad command line (argparse); 3 no
disturbance node found within ``--timeout``; 4 no answer from a service within ``--timeout``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

EXIT_OK = 0
EXIT_REFUSED = 1
EXIT_USAGE = 2  # argparse's
EXIT_NO_NODE = 3
EXIT_NO_ANSWER = 4


def build_parser() -> argparse.ArgumentParser:
    """The command line of apc_push."""
    parser = argparse.ArgumentParser(
        prog="apc_push",
        description="Push a link of the simulated robot through the disturbance node "
        "(sets its push.* parameters atomically, then calls /disturbance/push).",
        epilog="Exit status: 0 pushed, 1 refused (reason printed), 2 bad usage, "
        "3 no disturbance node found, 4 no answer.",
    )
    parser.add_argument(
        "--link", required=True, help="link to push, e.g. trunk (point A) or waist (point B)"
    )
    parser.add_argument(
        "--force",
        required=True,
        nargs=3,
        type=float,
        metavar=("FX", "FY", "FZ"),
        help="force in world axes [N]",
    )
    parser.add_argument(
        "--duration", required=True, type=float, help="how long the force acts [s] (> 0)"
    )
    parser.add_argument(
        "--offset",
        nargs=3,
        type=float,
        default=[0.0, 0.0, 0.0],
        metavar=("X", "Y", "Z"),
        help="application point in the link frame [m] (default: the link origin)",
    )
    parser.add_argument(
        "--delay",
        type=float,
        default=0.0,
        help="start this long after the current sim time [s] (default 0: the next step)",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=5.0,
        help="wall time to find the disturbance node and get each answer [s] (default 5)",
    )
    parser.add_argument(
        "--node", default="/disturbance", help="the disturbance node (default /disturbance)"
    )
    return parser


def run(args: argparse.Namespace) -> tuple[int, str]:
    """Set the parameters and push; returns (exit code, text to print)."""
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParametersAtomically
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger

    def doubles(values: list[float]) -> ParameterValue:
        return ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=list(values)
        )

    def double(value: float) -> ParameterValue:
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)

    context = Context()
    rclpy.init(context=context, args=["--ros-args"])
    node = rclpy.create_node(f"apc_push_{os.getpid()}", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        set_params = node.create_client(
            SetParametersAtomically, f"{args.node}/set_parameters_atomically"
        )
        push = node.create_client(Trigger, f"{args.node}/push")

        def wait_ready(client: object) -> bool:
            deadline = time.monotonic() + args.timeout
            while time.monotonic() < deadline:
                if client.service_is_ready():
                    return True
                executor.spin_once(timeout_sec=0.05)
            return client.service_is_ready()

        def call(client: object, request: object) -> object | None:
            future = client.call_async(request)
            executor.spin_until_future_complete(future, timeout_sec=args.timeout)
            return future.result() if future.done() else None

        if not (wait_ready(set_params) and wait_ready(push)):
            return EXIT_NO_NODE, (
                f"no disturbance node found: {args.node}/push and "
                f"{args.node}/set_parameters_atomically not available within {args.timeout:g} s"
            )
        request = SetParametersAtomically.Request()
        request.parameters = [
            Parameter(
                name="push.link",
                value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=args.link),
            ),
            Parameter(name="push.force", value=doubles(args.force)),
            Parameter(name="push.offset", value=doubles(args.offset)),
            Parameter(name="push.duration", value=double(args.duration)),
            Parameter(name="push.delay", value=double(args.delay)),
        ]
        result = call(set_params, request)
        if result is None:
            return EXIT_NO_ANSWER, f"no answer from {args.node}/set_parameters_atomically"
        if not result.result.successful:
            return EXIT_REFUSED, f"push refused: {result.result.reason}"
        response = call(push, Trigger.Request())
        if response is None:
            return EXIT_NO_ANSWER, f"no answer from {args.node}/push"
        return (EXIT_OK if response.success else EXIT_REFUSED), response.message
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``apc_push``."""
    args = build_parser().parse_args(argv)
    try:
        code, text = run(args)
    except KeyboardInterrupt:
        return 130
    print(text, file=sys.stdout if code == EXIT_OK else sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
