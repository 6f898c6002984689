"""What a 3D view of the fleet shows at one instant (numpy only).

The visualizer node and the docs' rendering draw this; nothing here is control
law, only geometry of the model (eq. (4): front point ``r_i = p_i + d_ac,i
[cos φ_i, sin φ_i]``) and of the graph (the desired relative positions ``z*``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import front_point
from .scenario import Scenario


@dataclass
class Scene:
    """One frame: ``base (N,2)``, ``heading (N,)``, ``front (N,2)``, ``desired (N,2)``,
    ``edges (M,2)`` (index pairs positive, negative end), ``scale`` (a marker size [m])."""

    base: np.ndarray
    heading: np.ndarray
    front: np.ndarray
    desired: np.ndarray
    edges: np.ndarray
    scale: float


def formation_scale(sc: Scenario) -> float:
    """A length for markers: a tenth of the desired formation's diameter (at least 0.05 m)."""
    desired = sc.graph.desired_positions()
    span = float(np.max(np.linalg.norm(desired[:, None, :] - desired[None, :, :], axis=-1)))
    return max(0.1 * span, 0.05)


@dataclass(frozen=True)
class SceneLayout:
    """What every frame of one scenario shares: ``d_ac (N,)``, the desired formation
    ``desired (N,2)`` centred at the origin, ``edges (M,2)`` and the marker ``scale``."""

    d_ac: np.ndarray
    desired: np.ndarray
    edges: np.ndarray
    scale: float


def scene_layout(sc: Scenario) -> SceneLayout:
    """The :class:`SceneLayout` of ``sc`` (a least-squares solve: made once per run)."""
    return SceneLayout(
        np.array([r.d_ac for r in sc.robots]),
        sc.graph.desired_positions(),
        np.stack([np.asarray(sc.graph.positive), np.asarray(sc.graph.negative)], axis=1),
        formation_scale(sc),
    )


def scene(sc: Scenario, q: np.ndarray, layout: SceneLayout | None = None) -> Scene:
    """The frame of the fleet state ``q (N,3)`` = ``(x_A, y_A, φ)`` per robot.

    The desired formation is placed where the fleet converges to it: the formation
    (translation-invariant, ``z*`` fixes relative positions only) centred at the
    front points' current centroid.  ``layout``: :func:`scene_layout` of ``sc``
    (made here when not given).
    """
    lay = scene_layout(sc) if layout is None else layout
    q = np.asarray(q, dtype=float).reshape(sc.n_robots, 3)
    front = front_point(q, lay.d_ac)
    desired = lay.desired + front.mean(axis=0)
    return Scene(q[:, :2].copy(), q[:, 2].copy(), front, desired, lay.edges, lay.scale)
