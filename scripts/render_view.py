"""Render one frame of a recorded 3D view (``/formation/markers`` and ``/<robot>/path``)
as a top-down PNG, drawing exactly what the bag's MarkerArray holds.

    python scripts/render_view.py BAG OUT.png [--time SECONDS]

The frame is the last MarkerArray stamped at or before ``--time`` (default: the last).
"""

from __future__ import annotations

import argparse
import math
import sys


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("bag")
    p.add_argument("out")
    p.add_argument("--time", type=float, default=math.inf)
    a = p.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from formation_control.contract.topics import PATH, TOPIC_MARKERS, topic_path, topic_spec

    def is_path(topic: str) -> bool:
        spec = topic_spec(topic)
        return spec is not None and spec.msgtype == PATH

    ts = get_typestore(Stores.ROS2_JAZZY)
    frame, paths = None, {}
    with Reader(a.bag) as reader:
        conns = [c for c in reader.connections if c.topic == TOPIC_MARKERS]
        conns += [c for c in reader.connections if is_path(c.topic)]
        if not conns:
            print(f"render_view: no {TOPIC_MARKERS} in {a.bag}", file=sys.stderr)
            return 1
        for conn, _t, raw in reader.messages(conns):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            stamp = msg.header.stamp if is_path(conn.topic) else msg.markers[0].header.stamp
            t = stamp.sec + 1e-9 * stamp.nanosec
            if t > a.time + 1e-9:
                continue
            if conn.topic == TOPIC_MARKERS:
                frame = (t, msg)
            else:
                paths[conn.topic] = msg
    if frame is None:
        print(f"render_view: no {TOPIC_MARKERS} in {a.bag}", file=sys.stderr)
        return 1
    t, msg = frame
    fig, ax = plt.subplots(figsize=(7, 6), constrained_layout=True)
    for _topic, path in sorted(paths.items()):
        xs = [ps.pose.position.x for ps in path.poses]
        ys = [ps.pose.position.y for ps in path.poses]
        ax.plot(xs, ys, lw=0.8, color="0.6")
    for m in msg.markers:
        rgba = (m.color.r, m.color.g, m.color.b, m.color.a)
        if m.ns == "robots":
            x, y = m.pose.position.x, m.pose.position.y
            phi = 2 * math.atan2(m.pose.orientation.z, m.pose.orientation.w)
            L = m.scale.x
            ax.arrow(x, y, L * math.cos(phi), L * math.sin(phi), width=0.3 * m.scale.y,
                     color=rgba, length_includes_head=True)  # fmt: skip
        elif m.ns == "names":
            ax.text(m.pose.position.x, m.pose.position.y + m.pose.position.z, m.text,
                    color=rgba, ha="center", fontsize=9)  # fmt: skip
        elif m.type == 5:  # LINE_LIST
            pts = [(q.x, q.y) for q in m.points]
            ls = "--" if m.ns == "desired_edges" else "-"
            for (x0, y0), (x1, y1) in zip(pts[::2], pts[1::2]):
                ax.plot([x0, x1], [y0, y1], ls, color=rgba, lw=1.2)
        elif m.type == 7:  # SPHERE_LIST
            ax.scatter([q.x for q in m.points], [q.y for q in m.points], s=120,
                       c=[(c.r, c.g, c.b, c.a) for c in m.colors], edgecolors="k")  # fmt: skip
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m] (frame world)")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"{TOPIC_MARKERS} and {topic_path('robot_i')} at t = {t:.2f} s\n"
        "arrows: robots (heading); solid: graph edges; circles + dashed: desired formation"
    )
    fig.savefig(a.out, dpi=110)
    print(f"{a.out}: frame at t = {t:.3f} s, {len(msg.markers)} markers, {len(paths)} paths")
    return 0


if __name__ == "__main__":
    sys.exit(main())
