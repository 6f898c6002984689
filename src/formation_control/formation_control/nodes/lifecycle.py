"""How a formation node process lives and ends: build, spin, stop signals, release.

:func:`run_nodes` (and :func:`run_node` for one node) is the ``main`` of every
executable but the recorder: init, build the nodes, spin until done, destroy
them and the ROS context.  A stop signal (SIGINT/SIGTERM) while the nodes are
built interrupts the building (:class:`StopSignals`, :class:`StopDuringBuild`);
while they spin it ends spinning.  :func:`release_ros` deletes the DDS
participant, watched against Fast DDS stalls (:data:`STALL_EXIT`) and hangs
(:func:`watch_teardown`).  docs/design.md, "Process set-up", says why.
"""

from __future__ import annotations

import faulthandler
import gc
import os
import signal
import sys
import threading

from formation_control.contract.signals import STOP_SIGNALS, ignore_all, ignore_repeats

from .common import ConfigError, make_executor, settle_heap, use_fastdds_profile

__all__ = [
    "RELEASE_TIMEOUT",
    "SPIN_SLICE",
    "STALL_EXIT",
    "StopDuringBuild",
    "StopSignals",
    "release_ros",
    "run_node",
    "run_nodes",
    "watch_teardown",
]


class StopDuringBuild(BaseException):
    """Raised by :class:`StopSignals` into the building of the nodes (not an ``Exception``:
    no ``except Exception`` on the way may take it)."""


class StopSignals:
    """SIGINT/SIGTERM for :func:`run_nodes`.

    While the nodes are built (:meth:`install`), the first stop signal raises
    :class:`StopDuringBuild` where the main thread is; ``run_nodes`` then
    destroys what exists and the ROS context, so the DDS participant leaves no
    shared-memory port behind (a port whose owner died costs every later
    participant that opens it a one-second health check).  A finalizer
    (``__del__``) cannot pass an exception on: Python prints it as "Exception
    ignored in ..." with a traceback and goes on, so while building, such a
    swallowed stop is silenced and raised again 5 ms later (SIGALRM), outside
    the finalizer.  While spinning (:meth:`attach`) the handler only resolves
    the run's future: the context stays valid until every node (with its timers
    and publishers) is destroyed, so no callback can publish into a shut-down
    context (rclpy's own handlers shut the context down at once, from the
    signal, while a callback may still be publishing: ``Failed to publish:
    publisher's context is invalid``).
    """

    RETRY = 0.005  # s until a stop swallowed by a finalizer is raised again

    def __init__(self) -> None:
        self.received: int | None = None
        self._future = None
        self._building = False  # a stop may be raised into the building
        self._installed = False
        self._hook = sys.unraisablehook

    def install(self) -> None:
        """Take the stop signals from now on (the nodes are being built)."""
        import signal

        self._building = self._installed = True
        self._hook = sys.unraisablehook
        sys.unraisablehook = self._unraisable
        signal.signal(signal.SIGALRM, self._interrupt_build)
        for sig in STOP_SIGNALS:
            signal.signal(sig, self._handler)

    def attach(self, future) -> None:
        """The nodes spin: a stop signal (or one that came already) resolves ``future``."""
        self._end_building()
        self._future = future
        if self.received is not None and not future.done():
            future.set_result("signal")

    def _end_building(self) -> None:
        import signal

        self._building = False
        if self._installed:
            self._installed = False
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, signal.SIG_IGN)
            sys.unraisablehook = self._hook

    def _handler(self, signum, frame) -> None:
        first = self.received is None
        if first:
            self.received = signum
            ignore_repeats()
        if self._future is not None:
            if not self._future.done():
                self._future.set_result("signal")
        elif first:
            self._interrupt_build(signum, frame)

    def _interrupt_build(self, _signum, _frame) -> None:
        if self._building:
            self._building = False  # once: run_nodes's cleanup must not be interrupted
            raise StopDuringBuild

    def _unraisable(self, info) -> None:
        if isinstance(info.exc_value, StopDuringBuild) and self._installed:
            import signal

            self._building = True
            signal.setitimer(signal.ITIMER_REAL, self.RETRY)
            return
        self._hook(info)

    def stopping(self) -> None:
        """The process is ending already; further stop signals are ignored (raising
        from a handler now would unwind through rclpy's C++ destructors:
        ``terminate called after throwing ... SystemExit``, abort).  A teardown
        still running after :data:`RELEASE_TIMEOUT` s prints every thread's stack
        and ends with status 1 (:func:`watch_teardown`)."""
        self._end_building()
        ignore_all()
        watch_teardown()


RELEASE_TIMEOUT = 5.0  # s: a ROS teardown still running then is hung


def watch_teardown() -> None:
    """From now on the process only tears down: if it still runs after
    :data:`RELEASE_TIMEOUT` s, print every thread's stack and end it with status 1
    (``faulthandler``'s own thread: it works while a C call holds the GIL), instead
    of waiting for the launch system's SIGKILL.  A hung teardown (seen rarely, in
    rclpy, after the nodes had logged their last line) then says where it hung."""
    faulthandler.dump_traceback_later(RELEASE_TIMEOUT, exit=True)


STALL_EXIT = 1.0  # s: a release still running then waits on Fast DDS (see release_ros)


def release_ros(executor=None, nodes=(), status: int = 0, prog: str = "") -> None:
    """Once the process has nothing left to lose (its files are closed): destroy
    ``nodes``, shut ``executor`` and the default context down and destroy the
    context, which deletes the DDS participant (the other participants see it leave
    at once, not when its lease runs out).  Nothing of ROS is left for the
    interpreter's own teardown (:func:`formation_control.contract.signals.exit_now`).

    Deleting DDS entities can busy-wait in Fast DDS while a discovery callback runs
    (eProsima/Fast-DDS#6513), and the processes of a run stop together, so they send
    each other exactly those callbacks: a release still running after
    :data:`STALL_EXIT` s ends the process with ``status`` and a line saying so
    (:func:`~formation_control.contract.signals.leave_if_stalled`).  Then the
    participant's shared-memory files stay behind (``tools/fastdds_shm.py`` removes
    them).  Also watched by :func:`watch_teardown` (armed here if not yet).  Both
    watches end with the release, so a caller may go on afterwards.
    """
    import rclpy

    from ..contract.signals import leave_if_stalled

    watch_teardown()
    disarm = leave_if_stalled(
        STALL_EXIT,
        status,
        f"{prog or 'formation_control'}: releasing ROS still runs after {STALL_EXIT} s "
        "(Fast DDS waits for a discovery callback, eProsima/Fast-DDS#6513): "
        "ending without it",
    )
    try:
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:
                pass
        if executor is not None:
            try:
                executor.shutdown(timeout_sec=0.5)
            except Exception:
                pass
        if rclpy.ok():
            rclpy.try_shutdown()
        gc.collect()  # nodes a stop left half-built hold the context until they are freed
        try:
            rclpy.get_default_context().destroy()
        except Exception:
            pass
    finally:
        # the release is over: a caller that goes on (not exit_now) is not ended later
        disarm()
        faulthandler.cancel_dump_traceback_later()


#: s: creating the nodes (the DDS participant, its endpoints) still running then is stuck
START_STALL = 20.0
#: set in the environment of a process that :func:`restart_if_stuck` started again
RESTARTED_ENV = "FORMATION_CONTROL_RESTARTED"


def restart_command(module: str) -> list[str]:
    """The command line that starts this executable again with the same arguments:
    its script (``sys.argv[0]``, the installed entry point) under this interpreter,
    or ``python -m formation_control.nodes.entry <module>`` where there is none."""
    if sys.argv and os.path.isfile(sys.argv[0]):
        return [sys.executable, *sys.argv]
    return [sys.executable, "-m", "formation_control.nodes.entry", module, *sys.argv[1:]]


def restart_if_stuck(after: float, command: list[str], prog: str):
    """If the process has not called the returned function ``after`` s from now,
    start it again with ``command`` (an exec: the same pid, log files and process
    group), once; if it was started that way already, print one line and end it
    with status 1.  A stop signal received meanwhile ends it with status 0 instead
    (the main thread, stuck in C, cannot run the handler).  Returns the disarming
    function (call it from the thread that armed it).

    For the creation of the nodes: Fast DDS can block it for good when a writer,
    remaking a shared-memory port whose listener failed the health check, waits on
    a mutex in that port's segment (``regenerate_port``; docs/performance.md,
    2026-12-23 tenth sitting): the process never gets past ``Node()``, and says
    nothing.  That wait releases the GIL, so a Python thread can act; a new process
    image has a new participant.
    """
    lock = threading.Lock()
    armed = [True]
    # the C-level handler writes each caught signal's number here, even while the
    # main thread cannot run the Python handler
    r, w = os.pipe()
    os.set_blocking(r, False)
    os.set_blocking(w, False)
    try:
        previous = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:  # not the main thread: no signal reaches this one's handlers
        previous = None

    def stop_received() -> bool:
        try:
            caught = os.read(r, 512)
        except BlockingIOError:
            return False
        return any(signum in STOP_SIGNALS for signum in caught)

    def fire() -> None:
        with lock:
            if not armed[0]:
                return
            if stop_received():
                print(
                    f"{prog}: stopped while creating its nodes, which Fast DDS still blocks "
                    f"after {after:g} s",
                    file=sys.stderr,
                    flush=True,
                )
                os._exit(0)
            if os.environ.get(RESTARTED_ENV) == "1":
                print(
                    f"{prog}: error: creating the nodes still runs after {after:g} s, "
                    "also after a restart (Fast DDS's shared-memory transport is stuck)",
                    file=sys.stderr,
                    flush=True,
                )
                os._exit(1)
            print(
                f"{prog}: warning: creating the nodes still runs after {after:g} s "
                "(Fast DDS's shared-memory transport is stuck); starting the process again",
                file=sys.stderr,
                flush=True,
            )
            sys.stdout.flush()
            os.execve(command[0], command, {**os.environ, RESTARTED_ENV: "1"})

    timer = threading.Timer(after, fire)
    timer.daemon = True
    timer.start()

    def disarm() -> None:
        with lock:
            if not armed[0]:
                return
            armed[0] = False
        timer.cancel()
        if previous is not None:
            signal.set_wakeup_fd(previous)
        os.close(r)
        os.close(w)

    return disarm


SPIN_SLICE = 0.1  # s: the Python signal handler runs between slices at the latest


def run_node(prog: str, make_node, args=None) -> int:
    """``main`` of a one-node executable: run ``make_node()`` until it reports finished."""
    from rclpy.task import Future

    def build():
        node = make_node()
        done = Future()
        node.on_finished = lambda: done.done() or done.set_result("finished")
        return [node], done

    return run_nodes(prog, build, args)


def run_nodes(prog: str, build, args=None) -> int:
    """Common ``main``: init, ``build() -> (nodes, done_future)``, spin, clean shutdown.

    Configuration errors (:class:`ConfigError`) print one line on stderr and
    return 2.  A stop signal (SIGINT/SIGTERM) while the nodes are built stops
    the building (:class:`StopSignals`); while they spin it resolves the done
    future, so spinning ends normally.  Either way every node is destroyed, then
    the context is shut down and destroyed (:func:`release_ros`).  The status is
    0, or a node's ``failure`` code (it refused to run, or the supervisor ended the
    run early) after its one line on stderr.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    use_fastdds_profile()
    nodes = []
    executor = None
    status = 0
    stop = StopSignals()
    try:
        try:
            stop.install()  # before rclpy.init: from then on the process holds a participant
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
            module = prog.removeprefix("formation_")
            started = restart_if_stuck(START_STALL, restart_command(module), prog)
            try:
                nodes, done = build()
            finally:
                started()
            settle_heap()
            executor = make_executor()
            for n in nodes:
                executor.add_node(n)
            stop.attach(done)
        except ConfigError as exc:
            stop.stopping()
            print(f"{prog}: error: {exc}", file=sys.stderr)
            status = 2
            return status
        except BaseException:
            stop.stopping()
            if stop.received is None:
                raise
            return 0  # stopped while starting (whatever the signal interrupted)
        try:
            while rclpy.ok() and not done.done():
                executor.spin_until_future_complete(done, timeout_sec=SPIN_SLICE)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        stop.stopping()
        for n in nodes:
            closer = getattr(n, "report", None)
            if closer is not None:
                closer()
        # a node that refused or a run that failed: its one line, a non-zero exit
        failures = [f for f in (getattr(n, "failure", None) for n in nodes) if f is not None]
        for _, line in failures[:1]:
            if line:
                print(f"{prog}: error: {line}", file=sys.stderr)
        status = max((code for code, _ in failures), default=0)
        return status
    finally:
        release_ros(executor, nodes, status, prog)
