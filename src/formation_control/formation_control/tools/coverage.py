"""What a bag lets the analysis see, and what not (metrics.json ``coverage``).

A recorded run can be shorter than planned (the run was aborted, or the bag
was not closed), one robot's stream can stop before the others (its process
died), and a restarted robot process starts its stamps again from 0 while the
recorder keeps logging.  The analysis states each of these instead of blending
them into its numbers:

* :func:`first_segment` splits every robot's stamped streams (odom, control,
  disturbance) where a header stamp goes back, and keeps the **first
  coherent segment**: the one that starts at the schedule's step 0 with the
  scenario's initial state of every robot.  A later segment is a restarted
  process running against robots that did not restart, so it is not a run of
  the scenario; it is reported (stamps, message counts), never analysed.
* :func:`coverage` compares the analysed interval with the planned duration
  (the announced schedule), names the robots whose stream stops early, the
  last phase the supervisor announced (a run that never reached ``finished``
  was stopped), the restarts, an unfinished bag's recovery and the foreign
  publishers the recorder saw on the recorded topics; each finding is also one
  line in ``warnings``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["coverage", "first_segment"]

_STREAMS = (
    ("t_odom", ("q", "nu"), "odom"),
    ("t_u", ("u",), "control"),
    ("t_d", ("d",), "disturbance"),
)


def _segments(t: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` index ranges of ``t`` between the points where it goes back.

    A restart goes back to a stamp the stream has already carried (its step
    counter starts again); a stamp that goes back to one not seen yet is only a
    reordering (messages recorded before the first ``/clock`` share one log
    time, and a bag's readers order ties by chunk), not a cut.
    """
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return []
    back = np.nonzero(np.diff(t) < 0.0)[0] + 1
    cuts = [int(j) for j in back if np.any(t[:j] == t[j])]
    bounds = [0, *cuts, t.size]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def first_segment(run: dict, scenario) -> dict:
    """Cut every robot's stamped streams in ``run`` (from ``read_run``) to their first
    segment, in place; returns ``{robot: [segment, ...]}`` of the robots that
    restarted, each segment ``{"topic", "first_stamp", "last_stamp", "messages"}``."""
    restarts: dict[str, list[dict]] = {}
    for spec in scenario.robots:
        r = run["robot"].get(spec.name)
        if r is None:
            continue
        for key_t, keys, topic in _STREAMS:
            segs = _segments(r[key_t])
            if len(segs) <= 1:
                continue
            t = r[key_t]
            restarts.setdefault(spec.name, []).extend(
                {
                    "topic": f"/{spec.name}/{topic}",
                    "first_stamp": float(t[a]),
                    "last_stamp": float(t[b - 1]),
                    "messages": int(b - a),
                }
                for a, b in segs
            )
            stop = segs[0][1]
            r[key_t] = t[:stop]
            for k in keys:
                r[k] = r[k][:stop]
    return restarts


def coverage(
    run: dict,
    scenario,
    sched: dict,
    t: np.ndarray,
    restarts: dict,
    recovery: dict | None = None,
    foreign: list[dict] | None = None,
) -> dict:
    """The ``coverage`` entry of metrics.json; see the module docstring.  ``foreign``:
    the foreign publishers the recorder saw (``bag.reader.foreign_publishers``)."""
    log_dt = 1.0 / float(scenario.log_rate)
    planned = float(sched.get("duration", scenario.schedule.duration))
    t_end = float(t[-1]) if len(t) else 0.0
    slack = 1.5 * log_dt  # one logged sample (plus rounding) may be missing at the end
    streams = {}
    for spec in scenario.robots:
        to = np.asarray(run["robot"][spec.name]["t_odom"], dtype=float)
        streams[spec.name] = {
            "first_stamp": float(to.min()) if to.size else None,
            "last_stamp": float(to.max()) if to.size else None,
            "messages": int(to.size),
        }
    ends = {n: s["last_stamp"] for n, s in streams.items() if s["last_stamp"] is not None}
    latest = max(ends.values(), default=0.0)
    phases = list(run.get("phases") or [])
    finished = any(p == "finished" for _, p in phases)
    last_phase = phases[-1][1] if phases else None
    ended_early = planned - t_end > slack
    warnings: list[str] = []
    if ended_early:
        why = []
        if not finished:
            why.append(
                "the supervisor never announced 'finished' (last phase "
                + (f"'{last_phase}' at {phases[-1][0]:.3f} s)" if phases else "none)")
            )
        if recovery is not None:
            why.append(f"the bag was not closed ({recovery['problem']})")
        short = [n for n, e in ends.items() if planned - e > slack and n not in restarts]
        if short and len(short) < len(ends):
            why.append(f"{', '.join(short)} stopped early")
        if restarts:
            why.append(f"{', '.join(restarts)} restarted")
        warnings.append(
            f"the run ended before its planned duration: analysed until {t_end:g} s of "
            f"{planned:g} s" + (f" ({'; '.join(why)})" if why else "")
        )
    for name, e in ends.items():
        if latest - e > slack and name not in restarts:
            warnings.append(
                f"{name}'s stream stops at {e:g} s while others go on to {latest:g} s; "
                f"the fleet is analysed only until {t_end:g} s"
            )
    for name, segs in restarts.items():
        odom = [s for s in segs if s["topic"].endswith("/odom")] or segs
        spans = ", ".join(f"{s['first_stamp']:g}-{s['last_stamp']:g} s" for s in odom)
        warnings.append(
            f"{name} restarted: its stamps go back {len(odom) - 1} time(s) ({spans}); "
            f"only the first segment is analysed (the fleet until {t_end:g} s)"
        )
    for f in foreign or []:
        seen = f.get("seen_at")
        warnings.append(
            f"{f['topic']} had a foreign publisher, node {f['node']}"
            + (f" (seen at {seen:.3f} s)" if isinstance(seen, (int, float)) else "")
            + ": its messages, if it sent any within the plausibility bounds, are in the "
            "bag among the owner's and cannot be told apart (no publisher identity per message)"
        )
    return {
        "planned_duration": planned,
        "analysed_from": float(t[0]) if len(t) else 0.0,
        "analysed_until": t_end,
        "ended_early": bool(ended_early),
        "finished": bool(finished),
        "last_phase": last_phase,
        "segment_analysed": "first",
        "streams": streams,
        "restarts": restarts,
        "foreign_publishers": list(foreign or []),
        "complete": not warnings,
        "warnings": warnings,
    }
