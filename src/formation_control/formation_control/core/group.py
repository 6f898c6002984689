"""A group of robots with equal shapes: its constant data and sampled step functions.

:class:`RobotGroup` stacks the scenario's per-robot data along a leading robot
axis and gives the plant (2) and exosystem (3) steps of the sampled scheme
(docs/design.md, "Discrete-time scheme") and the group's :class:`~.controller.Controller`
(23).  The reference simulation builds one group per shape
(:func:`group_robots`); the ROS nodes build a group of one robot and step it with
:class:`~.kernel.RobotKernel`.  No ODE solver here, so the nodes do not import one.
"""

from __future__ import annotations

import numpy as np

from . import model
from .autogain import AutoGain
from .controller import Controller, ControllerState
from .exosystem import phi_matrix, sylvester_T, transition
from .scenario import Scenario

__all__ = ["RobotGroup", "group_robots"]


class RobotGroup:
    """Constant data and step functions for a group of robots with equal shapes.

    ``indices`` are the robots' positions in ``scenario.robots``.  The ROS
    robot node builds a group of one.
    """

    def __init__(self, scenario: Scenario, indices: list[int]):
        self.indices = np.asarray(indices, dtype=int)
        specs = [scenario.robots[i] for i in indices]
        self.specs = specs
        self.names = [s.name for s in specs]
        self.n = len(specs)
        self.m = specs[0].dim
        self.p = specs[0].parametrization.size
        st = np.stack
        self.d_ac = np.array([s.d_ac for s in specs])
        self.M0 = st([s.M0 for s in specs])
        self.Psi = st([s.Psi for s in specs])
        self.mass = {flag: st([s.true_mass(flag) for s in specs]) for flag in (False, True)}
        self.Phi = {
            flag: st([phi_matrix(s.true_frequencies(flag), s.bias) for s in specs])
            for flag in (False, True)
        }
        self.frequency = {
            flag: st([s.true_frequencies(flag) for s in specs]) for flag in (False, True)
        }
        params = [s.parametrization for s in specs]
        self.auto = specs[0].Gamma is None
        if any((s.Gamma is None) != self.auto for s in specs):
            raise ValueError("a group mixes Gamma auto and explicit Gamma")
        auto = None
        if self.auto:
            auto = [
                AutoGain.build(
                    pz.Ca,
                    pz.Cb,
                    pz.cF,
                    s.K_Z,
                    sylvester_T(s.H, s.N, s.Psi, self.Phi[False][a]),
                    s.true_frequencies(False),
                )
                for a, (s, pz) in enumerate(zip(specs, params))
            ]
        self.controller = Controller(
            M0=self.M0,
            kappa=np.array([s.inertia_ratio for s in specs]),
            d_ac=self.d_ac,
            lambda_z=scenario.lambda_z,
            H=st([s.H for s in specs]),
            N=st([s.N for s in specs]),
            K_Z=st([s.K_Z for s in specs]),
            Gamma=None if self.auto else st([s.Gamma for s in specs]),
            R0=st([pz.R0 for pz in params]),
            Ca=st([pz.Ca for pz in params]),
            Cb=st([pz.Cb for pz in params]),
            cF=st([pz.cF for pz in params]),
            auto=auto,
        )
        self._E: dict[tuple[bool, float], np.ndarray] = {}

    # ----------------------------------------------------------- initial data
    def initial_plant(self) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.stack([s.initial_pose for s in self.specs]).astype(float),
            np.stack([s.initial_velocity for s in self.specs]).astype(float),
        )

    def initial_exosystem(self) -> np.ndarray:
        return np.stack([s.w0 for s in self.specs]).astype(float)

    def initial_controller(self) -> ControllerState:
        return self.controller.initial_state(
            np.stack([s.eta0 for s in self.specs]),
            np.stack([s.zeta0 for s in self.specs]),
            np.stack([s.xi_hat0 for s in self.specs]),
        )

    def true_parameters(self, mismatched: bool) -> np.ndarray:
        return np.stack([s.true_parameters(mismatched) for s in self.specs])

    # ------------------------------------------------------------- exosystem
    def disturbance(self, w: np.ndarray) -> np.ndarray:
        """``d = -Ψ w`` (3) with NOTES.md pin 3; ``w (n, m)`` -> ``(n, 2)``."""
        return -(self.Psi @ w[:, :, None])[:, :, 0]

    def exosystem_step(self, w: np.ndarray, h: float, mismatched: bool) -> np.ndarray:
        """Exact ``w(t + h) = exp(Φ^σ h) w(t)``."""
        key = (mismatched, h)
        if key not in self._E:
            self._E[key] = np.stack([transition(P, h) for P in self.Phi[mismatched]])
        return (self._E[key] @ w[:, :, None])[:, :, 0]

    def prepare(self, h: float) -> None:
        """Compute the step ``h``'s matrix exponentials (ZOH and exosystem) once."""
        self.controller.discretization(h)
        for flag in (False, True):
            key = (flag, h)
            if key not in self._E:
                self._E[key] = np.stack([transition(P, h) for P in self.Phi[flag]])

    # ----------------------------------------------------------------- plant
    def plant_step(self, q, nu, u, d0, d1, h: float, mismatched: bool):
        """One sampled plant step (:func:`model.plant_step`) with the true masses."""
        return model.plant_step(q, nu, u, d0, d1, self.mass[mismatched], h)


def group_robots(scenario: Scenario) -> list[RobotGroup]:
    """The fleet as groups of robots with equal ``(m, p)`` and gain kind (explicit or
    ``Gamma: auto``), in order of first appearance."""
    keys: dict[tuple[int, int, bool], list[int]] = {}
    for i, r in enumerate(scenario.robots):
        keys.setdefault((r.dim, r.parametrization.size, r.Gamma is None), []).append(i)
    return [RobotGroup(scenario, idx) for idx in keys.values()]
