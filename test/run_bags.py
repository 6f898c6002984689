"""Realistic formation bags for the recovery and coverage tests, without ROS processes.

:func:`write_sim_bag` runs the sampled reference simulation of a scenario and writes
what the nodes would publish at every logged step (odom, control, disturbance,
estimates, edges, phases, the announced schedule with the scenario's text) through
the recorder's own writer (``BagRecorder``), at log times equal to the stamps.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper_scenario.yaml"


def _stamp(T, t):
    sec = int(math.floor(t + 1e-12))
    ns = min(int(round((t - sec) * 1e9)), 999_999_999)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns)


def _header(T, t, frame):
    return T["std_msgs/msg/Header"](stamp=_stamp(T, t), frame_id=frame)


def odom(ts, t, x, y, yaw, v, w) -> bytes:
    T = ts.types
    vec = T["geometry_msgs/msg/Vector3"]
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        ),
    )
    twist = T["geometry_msgs/msg/Twist"](
        linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w)
    )
    msg = T["nav_msgs/msg/Odometry"](
        header=_header(T, t, "world"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )
    return bytes(ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


def wrench(ts, t, f, tau) -> bytes:
    T = ts.types
    vec = T["geometry_msgs/msg/Vector3"]
    msg = T["geometry_msgs/msg/WrenchStamped"](
        header=_header(T, t, "base_link"),
        wrench=T["geometry_msgs/msg/Wrench"](
            force=vec(x=f, y=0.0, z=0.0), torque=vec(x=0.0, y=0.0, z=tau)
        ),
    )
    return bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped"))


def f64(ts, data) -> bytes:
    T = ts.types
    msg = T["std_msgs/msg/Float64MultiArray"](
        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
        data=np.asarray(data, float),
    )
    return bytes(ts.serialize_cdr(msg, "std_msgs/msg/Float64MultiArray"))


def string(ts, text) -> bytes:
    return bytes(
        ts.serialize_cdr(ts.types["std_msgs/msg/String"](data=text), "std_msgs/msg/String")
    )


def simulate(duration: float, scenario_path: Path = PAPER):
    from formation_control.core.scenario import load_scenario
    from formation_control.core.simulation import simulate as sim

    sc = load_scenario(scenario_path)
    return sc, sim(sc, time="sampled", rate=sc.rate, duration=duration)


def write_sim_bag(
    path: Path,
    sc,
    res,
    *,
    planned: float | None = None,
    until: float | None = None,
    stop: dict | None = None,
    restart: dict | None = None,
    finished: bool | None = None,
    close: bool = True,
    estimates_until: dict | None = None,
):
    """Write the logged samples of ``res`` as a lockstep bag; returns the BagRecorder.

    ``planned``: the announced duration (default: the simulated one); ``until``:
    no messages after this stamp (an aborted run); ``stop``: ``{robot: t}`` that
    robot publishes nothing after ``t``; ``restart``: ``{robot: t}`` after ``t``
    that robot publishes again from its first sample (stamps from 0) for the rest
    of the run; ``finished``: announce the ``finished`` phase (default: when the
    run is not cut by ``until``); ``close=False`` leaves the bag open;
    ``estimates_until``: ``{robot: t}`` that robot's estimates stop after ``t`` (the rest
    of its messages go on).
    """
    from rosbags.typesys import Stores, get_typestore

    from formation_control.bag.topics import contract_topic, scenario_topics
    from formation_control.bag.writer import BagRecorder

    ts = get_typestore(Stores.ROS2_JAZZY)
    rate, log_rate = float(sc.rate), float(sc.log_rate)
    every = int(round(rate / log_rate))
    T = float(res.t[-1])
    planned = T if planned is None else planned
    if finished is None:
        finished = until is None
    names = [r.name for r in sc.robots]
    bag = BagRecorder(path)
    for topic in scenario_topics(names, sc.graph.n_edges):
        msgtype, qos = contract_topic(topic)
        bag.add_topic(topic, msgtype, qos)
    sched = {
        "mode": "lockstep",
        "rate": rate,
        "log_rate": log_rate,
        "duration": planned,
        "mismatch_time": sc.schedule.mismatch_time,
        "adaptation_time": sc.schedule.adaptation_time,
        "n_steps": int(round(planned * rate)),
        "log_every": every,
        "adaptation": True,
        "scenario_path": str(sc.path),
        "scenario_yaml": Path(sc.path).read_text(),
    }
    bag.write("/formation/schedule", 0, string(ts, json.dumps(sched)))
    bag.write("/formation/phase", 0, string(ts, "nominal"))
    stop, restart, est_until = stop or {}, restart or {}, estimates_until or {}
    n = res.t.size
    for j in range(n):
        t = float(res.t[j])
        if until is not None and t > until + 1e-9:
            break
        ns = int(round(t * 1e9))
        for i, name in enumerate(names):
            if name in stop and t > stop[name] + 1e-9:
                continue
            jj, tt = j, t
            if name in restart and t > restart[name] + 1e-9:
                jj = j - int(round((restart[name] + 1.0 / log_rate) * log_rate))
                tt = float(res.t[jj])
            q, nu, u, d = res.q[jj, i], res.nu[jj, i], res.u[jj, i], res.d[jj, i]
            bag.write(f"/{name}/odom", ns, odom(ts, tt, q[0], q[1], q[2], nu[0], nu[1]))
            bag.write(f"/{name}/control", ns + 1, wrench(ts, tt, u[0], u[1]))
            bag.write(f"/{name}/disturbance", ns + 2, wrench(ts, tt, d[0], d[1]))
            if not (name in est_until and t > est_until[name] + 1e-9):
                bag.write(f"/{name}/estimates", ns + 3, f64(ts, res.xi_hat[i][jj]))
        for l in range(sc.graph.n_edges):
            bag.write(f"/formation/edge_{l + 1}", ns + 4, odom(ts, t, 0.0, 0.0, 0.0, 0.0, 0.0))
        for name, t_ph in (
            ("mismatch", sc.schedule.mismatch_time),
            ("adaptation", sc.schedule.adaptation_time),
        ):
            if abs(t - t_ph) < 0.5 / log_rate:
                bag.write("/formation/phase", ns + 5, string(ts, name))
        bag.write("/clock", ns + 6, _clock(ts, t))
    if finished:
        bag.write("/formation/phase", int(round(T * 1e9)) + 7, string(ts, "finished"))
    if close:
        bag.close()
    return bag


def _clock(ts, t) -> bytes:
    T = ts.types
    return bytes(
        ts.serialize_cdr(
            T["rosgraph_msgs/msg/Clock"](clock=_stamp(T, t)), "rosgraph_msgs/msg/Clock"
        )
    )
