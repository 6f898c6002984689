"""Progress displays of the command-line tools (terminal output only, no math).

:class:`ProgressBar` is ``formation_sim``'s bar (the ``progress`` callback of
``simulate``); :class:`Listener` is ``formation_demo``'s rclpy listener of
``/clock``, ``/formation/phase`` and the start (``/formation/schedule``'s
``start_time``) and :class:`RunProgress` its display; :func:`value_at` reads a
sampled counter (the children's CPU) at an instant between two samples.
"""

from __future__ import annotations

import sys
import time

from formation_control.bag.cdr import cdr_stamp
from formation_control.contract.schedule import Schedule
from formation_control.contract.timing import stamp_seconds
from formation_control.contract.topics import TOPIC_CLOCK, TOPIC_PHASE, TOPIC_SCHEDULE

__all__ = ["ProgressBar", "RunProgress", "Listener", "value_at"]


def value_at(samples: list[tuple[float, float]], t: float) -> float | None:
    """A counter sampled as ``[(time, value), ...]`` (times increasing) at time ``t``:
    linear between the samples around ``t``, the nearest sample outside them, ``None``
    without samples.  The demo's loop samples the children's CPU between blocking waits
    that can last a second while they start, so the last sample before an instant can
    be far from it."""
    if not samples:
        return None
    if t <= samples[0][0]:
        return samples[0][1]
    for (t0, v0), (t1, v1) in zip(samples, samples[1:]):
        if t0 <= t <= t1:
            return v0 if t1 == t0 else v0 + (v1 - v0) * (t - t0) / (t1 - t0)
    return samples[-1][1]


class ProgressBar:
    """A one-line progress bar on a terminal (nothing when not a TTY)."""

    def __init__(self, total: float, label: str, stream=None, enabled: bool | None = None):
        self.total, self.label = total, label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last = -1

    def __call__(self, t: float) -> None:
        """Show simulated time ``t`` (the ``progress`` callback of ``simulate``)."""
        if not self.enabled:
            return
        pct = int(100 * min(t / self.total, 1.0)) if self.total > 0 else 100
        if pct == self._last:
            return
        self._last = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        el = time.perf_counter() - self.start
        self.stream.write(f"\r{self.label} [{bar}] {pct:3d}%  t={t:6.2f}s  {el:5.1f}s wall")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


class RunProgress:
    """A demo run's progress: one-line bar on a TTY, plain lines every ``period`` s otherwise."""

    def __init__(self, total: float, stream=None, quiet: bool = False, period: float = 2.0):
        self.total = total
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.quiet = quiet
        self.period = period
        self.start = time.monotonic()
        self._last_print = -1e9
        self._last_text = ""
        self._open_line = False

    def update(self, t: float | None, phase: str | None, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        wall = now - self.start
        tt = t if t is not None else 0.0
        frac = min(tt / self.total, 1.0) if self.total > 0 else 1.0
        rtf = tt / wall if wall > 0 else 0.0
        ph = phase or "waiting"
        if self.tty:
            if not force and now - self._last_print < 0.1:
                return
            width = 30
            fill = int(round(frac * width))
            text = (
                f"\r[{'#' * fill}{'.' * (width - fill)}] {100 * frac:5.1f}%"
                f"  t={tt:7.3f}/{self.total:g}s"
                f"  {ph:<10s} wall {wall:6.1f}s  RTF {rtf:5.2f}"
            )
            self.stream.write(text)
            self.stream.flush()
            self._open_line = True
        else:
            if not force and now - self._last_print < self.period:
                return
            self.stream.write(
                f"[demo] t={tt:.3f}/{self.total:g} s ({100 * frac:.0f}%) phase={ph}"
                f" wall={wall:.1f} s RTF={rtf:.2f}\n"
            )
            self.stream.flush()
        self._last_print = now

    def newline(self) -> None:
        if self._open_line:
            self.stream.write("\n")
            self.stream.flush()
            self._open_line = False


class Listener:
    """A tiny rclpy node: latest ``/clock`` (raw CDR, not deserialized) and the phase."""

    def __init__(self):
        from formation_control.nodes.entry import skip_code_generator

        skip_code_generator()  # before the first message type support loads
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import String

        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("formation_demo_monitor", context=self.context)
        self.t: float | None = None
        self.phase: str | None = None
        self.phases: list[str] = []
        latched = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.node.create_subscription(String, TOPIC_PHASE, self._on_phase, latched)
        # the start (latched, so it arrives even when this listener discovers the run late)
        self.start_time: float | None = None  # the supervisor's system time at the start [s]
        self.node.create_subscription(String, TOPIC_SCHEDULE, self._on_schedule, latched)
        # best effort, keep-last 1: never back-pressures the supervisor's reliable /clock
        clock_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT
        )
        self.node.create_subscription(Clock, TOPIC_CLOCK, self._on_clock, clock_qos, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_phase(self, msg) -> None:
        self.phase = msg.data
        if not self.phases or self.phases[-1] != msg.data:
            self.phases.append(msg.data)

    def _on_schedule(self, msg) -> None:
        sch = Schedule.from_json(msg.data)
        if sch is not None and sch.start_time:
            self.start_time = sch.start_time

    def _on_clock(self, raw: bytes) -> None:
        stamp = cdr_stamp(raw)
        if stamp is not None:
            self.t = stamp_seconds(*stamp)

    def spin_once(self, timeout: float) -> None:
        try:
            self.executor.spin_once(timeout_sec=timeout)
        except Exception:  # context shut down
            time.sleep(timeout)

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=0.5)
            self.node.destroy_node()
            self._rclpy.shutdown(context=self.context)
        except Exception:
            pass
