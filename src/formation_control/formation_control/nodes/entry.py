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


def _run(module: str) -> NoReturn:
    install_early()
    skip_code_generator()
    exit_now(importlib.import_module(f"formation_control.nodes.{module}").main())


def robot() -> NoReturn:
    _run("robot")


def exosystem() -> NoReturn:
    _run("exosystem")


def supervisor() -> NoReturn:
    _run("supervisor")


def recorder() -> NoReturn:
    _run("recorder")


def visualizer() -> NoReturn:
    _run("visualizer")


if __name__ == "__main__":
    sys.exit(_run(sys.argv.pop(1)))
