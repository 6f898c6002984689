"""Console entry points of the nodes: the stop signals are handled before anything loads.

Importing a node module (rclpy, numpy, scipy) takes about a second; a SIGINT or
SIGTERM in that time must still end the process with status 0 and no
traceback.  Until :func:`~formation_control.nodes.common.run_nodes` spins, a
stop signal raises ``SystemExit(0)`` (no traceback; ``finally`` blocks run;
:func:`formation_control.contract.signals.install_early`); while spinning, it
only asks the executor to stop (see ``common.StopSignals``).
"""

from __future__ import annotations

import importlib
import sys

from formation_control.contract.signals import install_early


def _run(module: str) -> int:
    install_early()
    return importlib.import_module(f"formation_control.nodes.{module}").main()


def robot() -> int:
    return _run("robot")


def exosystem() -> int:
    return _run("exosystem")


def supervisor() -> int:
    return _run("supervisor")


def recorder() -> int:
    return _run("recorder")


def visualizer() -> int:
    return _run("visualizer")


if __name__ == "__main__":
    sys.exit(_run(sys.argv.pop(1)))
