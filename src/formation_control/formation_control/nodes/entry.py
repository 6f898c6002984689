"""Console entry points of the nodes: the stop signals are handled before anything loads.

Importing a node module (rclpy, numpy, scipy) takes about a second; a SIGINT or
SIGTERM in that time must still end the process with status 0 and no
traceback.  Until :func:`~formation_control.nodes.lifecycle.run_nodes` takes the
signals over, a stop signal ends the process at once with status 0
(:func:`formation_control.contract.signals.install_early`: it has created
nothing yet); from then on it stops the building of the nodes or their
spinning, and they and the ROS context are destroyed (``lifecycle.StopSignals``).
Once ``main`` has released its nodes, files and ROS context the process ends
without the interpreter's teardown
(:func:`~formation_control.contract.signals.exit_now`).  The message packages'
code generator is not imported (:func:`skip_code_generator`).
"""

from __future__ import annotations

import importlib
import signal
import sys
from typing import NoReturn

from formation_control.contract.signals import exit_now, install_early


def skip_code_generator() -> None:
    """Keep ``rosidl_generator_py``'s code generator out of this process.

    Every message type's type support imports the package ``rosidl_generator_py``
    (for ``import_type_support``), whose ``__init__`` also imports its code generator
    (``rosidl_parser``, ``lark``, ``em``: about 25 ms of CPU per process) only to offer
    ``generate_py``, in a ``try`` that tolerates an ``ImportError``.  A node process
    never generates code; ``None`` in ``sys.modules`` makes that one import fail.
    """
    sys.modules.setdefault("rosidl_generator_py.generate_py_impl", None)


def start(module: str, unblock: set[signal.Signals] | None = None) -> NoReturn:
    """Run node module ``module``'s ``main`` and end the process with its status.

    ``unblock``: the signal mask to restore once the early stop handlers are in (a
    process forked with the stop signals blocked, :mod:`formation_control.tools.forked`).
    """
    install_early()
    if unblock is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, unblock)
    skip_code_generator()
    exit_now(importlib.import_module(f"formation_control.nodes.{module}").main())


def robot() -> NoReturn:
    start("robot")


def exosystem() -> NoReturn:
    start("exosystem")


def supervisor() -> NoReturn:
    start("supervisor")


def recorder() -> NoReturn:
    start("recorder")


def visualizer() -> NoReturn:
    start("visualizer")


if __name__ == "__main__":
    sys.exit(start(sys.argv.pop(1)))
