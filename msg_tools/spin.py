"""Serve a node until its context shuts down, without a traceback when a signal ends it.

rclpy's signal handler shuts the context down from inside whatever the executor was doing, so
a SIGINT/SIGTERM can surface as an ``RCLError`` ("the given context is not valid", raised while
building the next wait set) or, inside the events executor's C++ call, as a pybind11
``RuntimeError``, instead of ``KeyboardInterrupt`` or ``ExternalShutdownException``. Only a
failure while the context is still valid is an error; `spin` tells the two apart so that every
node stops cleanly however the signal lands (``apc_sim`` drives its own loop and uses
`shutting_down` the same way).
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

__all__ = ["construct", "exit_if_stuck", "ignore_signals", "native_exit_timer", "node_main",
           "run_loop", "shutting_down", "spin"]

#: How long [s] a failure is given for the context to report the shutdown that caused it.
SHUTDOWN_GRACE_S = 1.0
#: How long [s] a node process's clean-up may take before the process exits without it.
TEARDOWN_LIMIT_S = 10.0


def shutting_down(context: Any, grace: float = SHUTDOWN_GRACE_S) -> bool:
    """True if ``context`` is shut down or shuts down within ``grace`` [s] (rclpy's signal
    handler may still be on its way when the executor fails)."""
    deadline = time.monotonic() + grace
    while context.ok() and time.monotonic() < deadline:
        time.sleep(0.01)
    return not context.ok()


def spin(node: Any, executor: Any) -> None:
    """Serve ``node`` with ``executor`` until its context shuts down.

    ``spin_once`` in a loop, not ``spin()``: the events executor's ``spin()`` does not return to
    Python (signals would not be seen). Returns normally on a shutdown however it surfaces.

    Raises:
        RCLError, RuntimeError: a failure while the context is still valid.
    """
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    executor.add_node(node)
    context = node.context
    try:
        while context.ok():
            try:
                executor.spin_once(timeout_sec=0.1)
            except ExternalShutdownException:
                return
            except (_rclpy.RCLError, RuntimeError):
                if not shutting_down(context):
                    raise
    finally:
        try:
            executor.remove_node(node)
        except Exception:  # noqa: BLE001 - an executor already torn down by the shutdown
            pass


def run_loop(node: Any) -> None:
    """Run a node that drives its own loop (``node.run(executor)``: apc_sim, apc_controller),
    with a single-threaded executor for its timers and services, until its context shuts down.

    Raises:
        RCLError, RuntimeError: a failure while the context is still valid.
    """
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        node.run(executor)
    except (_rclpy.RCLError, RuntimeError):
        if not shutting_down(node.context):  # not the shutdown racing a publish or a wait
            raise


def ignore_signals() -> None:
    """Ignore SIGINT and SIGTERM from now on: called once a node is shutting down, so that a
    second Ctrl-C (or a launcher's SIGINT to the whole group) does not interrupt the clean-up
    (destroying entities, closing a bag) with a KeyboardInterrupt and a traceback. The clean-up
    is bounded; a node that must die now still can with SIGKILL."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def exit_if_stuck(program: str, code: int, limit: float | None = None) -> threading.Timer:
    """Exit the process with ``code`` if it is still running ``limit`` [s] from now
    (`TEARDOWN_LIMIT_S` by default; armed when a node's clean-up starts).

    Seen once (2026-12-21, run 6 of a fresh-clone CI series, one core busy): ``apc_sim``
    refused a parameter, printed its one line, and then spun at 80 % of a core for more than
    9 minutes, until killed,
    its main thread in ``rcl_node_fini`` -> ``rmw_fastrtps_shared_cpp::destroy_participant`` ->
    ``DomainParticipant::set_listener`` (which waits, spinning, for the participant's listener
    callbacks to end: eProsima/Fast-DDS#6513, open), while a Fast DDS receive thread sat in
    ``onWriterDiscovery`` blocked on a mutex (three other participants were starting on the
    same domain). A hung process holds a launcher, a test or a shell for ever; one that exits
    late without its middleware clean-up only leaves what a crashed one would.

    Two timers: a Python thread at ``limit``, which says why on stderr, and a native one
    (`native_exit_timer`) at ``limit + NATIVE_MARGIN_S``, which needs neither the GIL nor a
    running interpreter: rclpy's calls into rcl keep the GIL, so a clean-up stuck inside one
    (the hang above) stops every Python thread, and the interpreter's own finalization stops
    them too. Seen 2026-12-25 in a CI run: ``apc_disturbance`` refused a schedule and was still
    running 20 s later, its output not kept; where it hung is not known.
    """

    if limit is None:
        limit = TEARDOWN_LIMIT_S

    def give_up() -> None:
        sys.stderr.write(f"{program}: the middleware's clean-up did not end within {limit:g} s "
                         "(a Fast DDS participant stuck in its destruction); exiting without "
                         "it\n")
        sys.stderr.flush()
        os._exit(code)

    native_exit_timer(limit + NATIVE_MARGIN_S, code)
    timer = threading.Timer(limit, give_up)
    timer.daemon = True
    timer.start()
    return timer


#: How much later [s] than the Python timer of `exit_if_stuck` its native timer fires.
NATIVE_MARGIN_S = 1.0


class _SigevThread(ctypes.Structure):
    _fields_ = [("function", ctypes.c_void_p), ("attribute", ctypes.c_void_p)]


class _SigevUnion(ctypes.Union):
    _fields_ = [("pad", ctypes.c_int * 12), ("thread", _SigevThread)]


class _Sigevent(ctypes.Structure):
    """Linux's ``struct sigevent`` (64 bytes; ``sigev_value`` is a pointer-sized union)."""

    _fields_ = [("value", ctypes.c_void_p), ("signo", ctypes.c_int), ("notify", ctypes.c_int),
                ("un", _SigevUnion)]


class _Timespec(ctypes.Structure):
    _fields_ = [("sec", ctypes.c_long), ("nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("interval", _Timespec), ("value", _Timespec)]


_SIGEV_THREAD = 2
_CLOCK_MONOTONIC = 1


def native_exit_timer(delay: float, code: int) -> bool:
    """Make the C library call ``_exit(code)`` in a thread of its own ``delay`` [s] from now
    (a POSIX timer, ``SIGEV_THREAD``, whose function is ``_exit`` and whose value is
    ``code``): no Python runs, so neither a call that keeps the GIL nor the interpreter's
    finalization can hold it back. False where the C library has no such timer (not Linux):
    then only the Python timer of `exit_if_stuck` is left."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        create, settime, exit_now = libc.timer_create, libc.timer_settime, libc._exit
    except (OSError, AttributeError):
        return False
    event = _Sigevent(value=code, notify=_SIGEV_THREAD)
    event.un.thread.function = ctypes.cast(exit_now, ctypes.c_void_p).value
    timer_id = ctypes.c_void_p()
    if create(_CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer_id)) != 0:
        return False
    seconds = max(delay, 1e-3)
    when = _Itimerspec(value=_Timespec(int(seconds), int(seconds % 1.0 * 1e9)))
    return settime(timer_id, 0, ctypes.byref(when), None) == 0


def construct(
    node_class: type, program: str, refused: Callable[[BaseException], None] | None = None
) -> Any:
    """``node_class()``, except that a node whose ``__init__`` fails (parameters refused after
    the rcl node exists) is destroyed here, its entities with it, before the error goes on,
    under `exit_if_stuck` (exit code 2): not left to the garbage collector, where that
    teardown would run unwatched and in no defined order. ``refused(exc)`` runs first (the
    one line that says why: a destruction that hangs must not swallow it)."""
    node = node_class.__new__(node_class)
    try:
        node.__init__()
    except BaseException as exc:
        if refused is not None:
            refused(exc)
        exit_if_stuck(program, 2)
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001 - rclpy's Node.__init__ itself failed: nothing to free
            pass
        raise
    return node


def node_main(
    program: str,
    help_text: Callable[[], str],
    make_node: type,
    args: list[str] | None = None,
    loop: Callable[[Any], None] = run_loop,
    config_errors: tuple[type[Exception], ...] = (),
) -> int:
    """The process of one node (``apc_sim``, ``apc_controller``, ``apc_disturbance``); returns
    its exit code.

    ``-h``/``--help`` (also after ``--ros-args``) prints ``help_text()`` and returns 0 without
    starting rclpy; a command line rcl refuses, or parameters the node refuses
    (``config_errors`` and rclpy's parameter exceptions, raised by ``make_node()``, which is
    destroyed then: `construct`), are one line on stderr (written before that destruction)
    and 2; then ``loop(node)`` until a
    signal or a shutdown, and the clean-up (``node.close()`` where the node has one, then
    destroy, shutdown) with further signals ignored, bounded by `exit_if_stuck`: 0.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from msg_tools.params import help_requested
    from msg_tools.ros_params import STARTUP_ERRORS, init_node_process, startup_failure

    if help_requested(sys.argv[1:] if args is None else args):
        print(help_text(), end="")
        return 0
    if init_node_process(program, args):
        return 2
    node = None
    try:
        refusals = (*config_errors, *STARTUP_ERRORS)

        def say_why(exc: BaseException) -> None:
            if isinstance(exc, refusals):  # bad configuration: one line, exit 2
                startup_failure(program, exc)

        try:
            node = construct(make_node, program, say_why)
        except refusals:
            return 2
        loop(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ignore_signals()  # a second signal must not interrupt the clean-up
        if node is not None:
            exit_if_stuck(program, 0)
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
