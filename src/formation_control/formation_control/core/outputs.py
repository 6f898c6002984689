"""Run outputs shared by ``formation_sim``, ``formation_analyze`` and the demo.

``write_outputs(result, out_dir)`` writes

* ``timeseries.csv`` — header ``t,formation_error,Z_norm,net_input_norm`` then,
  per robot ``<name>_x, _y, _phi, _v, _omega, _u_force, _u_torque, _d_force,
  _d_torque, _frequency<h>, _xi_hat<j>, _xi_true<j>``; values at full precision;
* ``metrics.json`` — phase summaries (:func:`metrics`);
* ``figure2.png`` — the paper's Figure 2: ``‖Z‖``, ``‖z̃‖``, ``‖u + d‖`` on
  log axes with the mismatch and adaptation events marked.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .simulation import Result, fleet_norms

__all__ = ["metrics", "write_outputs", "write_timeseries", "plot_figure2", "plot_paths"]

NORM_COLUMNS = ("formation_error", "Z_norm", "net_input_norm")


def _columns(result: Result) -> tuple[list[str], np.ndarray]:
    norms = fleet_norms(result.scenario, result.q, result.nu, result.u, result.d)
    names = ["t", *NORM_COLUMNS]
    cols = [result.t] + [norms[c] for c in NORM_COLUMNS]
    for i, r in enumerate(result.scenario.robots):
        n = r.name
        names += [f"{n}_{c}" for c in ("x", "y", "phi", "v", "omega")]
        cols += [result.q[:, i, 0], result.q[:, i, 1], result.q[:, i, 2]]
        cols += [result.nu[:, i, 0], result.nu[:, i, 1]]
        names += [f"{n}_u_force", f"{n}_u_torque", f"{n}_d_force", f"{n}_d_torque"]
        cols += [result.u[:, i, 0], result.u[:, i, 1], result.d[:, i, 0], result.d[:, i, 1]]
        if result.frequency is not None and result.frequency[i] is not None:
            f = result.frequency[i]
            names += [f"{n}_frequency{h + 1}" for h in range(f.shape[1])]
            cols += [f[:, h] for h in range(f.shape[1])]
        if result.xi_hat is not None and result.xi_hat[i] is not None:
            x = result.xi_hat[i]
            names += [f"{n}_xi_hat{j + 1}" for j in range(x.shape[1])]
            cols += [x[:, j] for j in range(x.shape[1])]
        if result.xi_true is not None and result.xi_true[i] is not None:
            x = result.xi_true[i]
            names += [f"{n}_xi_true{j + 1}" for j in range(x.shape[1])]
            cols += [x[:, j] for j in range(x.shape[1])]
    return names, np.column_stack(cols)


def write_timeseries(result: Result, path: Path) -> None:
    names, data = _columns(result)
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")


def _value_before(t, y, t_event):
    idx = np.nonzero(t < t_event - 1e-12)[0]
    return float(y[idx[-1]]) if idx.size else None


def _settle_time(t, y, t_from, threshold):
    """Time after ``t_from`` from which ``y`` stays below ``threshold`` (None if never)."""
    mask = t >= t_from - 1e-12
    tt, yy = t[mask], y[mask]
    if tt.size == 0 or yy[-1] >= threshold:
        return None
    above = np.nonzero(yy >= threshold)[0]
    k = 0 if above.size == 0 else above[-1] + 1
    return float(tt[k] - t_from)


def _clean(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def metrics(result: Result) -> dict:
    """Phase summaries of a run: error at the end of each phase, recovery times."""
    sc = result.scenario
    t = result.t
    norms = fleet_norms(sc, result.q, result.nu, result.u, result.d)
    fe = norms["formation_error"]
    T = float(t[-1])
    sch = sc.schedule
    bounds = [("nominal", 0.0, min(sch.mismatch_time, T))]
    if sch.mismatch_time < T:
        bounds.append(("mismatch", sch.mismatch_time, min(sch.adaptation_time, T)))
    if sch.adaptation_time < T:
        bounds.append(
            ("adaptation" if result.adaptation else "no_adaptation", sch.adaptation_time, T)
        )
    phases = []
    for name, a, b in bounds:
        last = b >= T
        mask = (t >= a - 1e-12) & ((t < b - 1e-12) | (last & (t <= b + 1e-12)))
        if not mask.any():
            continue
        k_end = np.nonzero(mask)[0][-1]
        phases.append(
            {
                "name": name,
                "start": a,
                "end": b,
                "t_last_sample": float(t[k_end]),
                "formation_error_end": float(fe[k_end]),
                "Z_norm_end": float(norms["Z_norm"][k_end]),
                "net_input_norm_end": float(norms["net_input_norm"][k_end]),
                "formation_error_max": float(fe[mask].max()),
                "formation_error_min": float(fe[mask].min()),
            }
        )
    out: dict = {
        "scenario": sc.name,
        "mode": result.mode,
        "rate": result.rate,
        "adaptation": result.adaptation,
        "duration": T,
        "samples": int(t.size),
        "wall_time_s": result.wall_time or None,  # None: not a simulation (a bag)
        "phases": phases,
        "formation_error_initial": float(fe[0]),
        "formation_error_final": float(fe[-1]),
        "formation_error_before_mismatch": _value_before(t, fe, sch.mismatch_time),
    }
    ref = _value_before(t, fe, sch.adaptation_time)
    if ref is not None and sch.adaptation_time < T:
        out["recovery"] = {
            "formation_error_before_adaptation": ref,
            "time_to_1_percent_s": _settle_time(t, fe, sch.adaptation_time, 0.01 * ref),
            "time_to_1e-6_s": _settle_time(t, fe, sch.adaptation_time, 1e-6),
        }
    out.update(result.meta)
    return json.loads(json.dumps(out, default=float), parse_constant=lambda _: None)


def plot_figure2(result: Result, path: Path) -> None:
    """Figure 2: ``‖Z‖``, ``‖z̃‖`` and ``‖u + d‖`` over time, log axes, events marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = result.scenario
    norms = fleet_norms(sc, result.q, result.nu, result.u, result.d)
    t = result.t
    panels = [
        ("Z_norm", r"$\|Z\|$  (velocity error)", "tab:blue"),
        ("formation_error", r"$\|\tilde z\|$  (formation error) [m]", "tab:red"),
        ("net_input_norm", r"$\|u + d\|$  (net input)", "tab:green"),
    ]
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    sch = sc.schedule
    T = float(t[-1])
    for ax, (key, label, color) in zip(axes, panels, strict=True):
        y = np.maximum(norms[key], 1e-17)
        ax.semilogy(t, y, color=color, lw=1.0)
        ax.set_ylabel(label)
        ax.grid(True, which="major", alpha=0.3)
        if sch.mismatch_time < T:
            ax.axvspan(sch.mismatch_time, min(sch.adaptation_time, T), color="0.9", zorder=0)
            ax.axvline(sch.mismatch_time, color="k", ls="--", lw=0.8)
        if sch.adaptation_time < T:
            ax.axvline(sch.adaptation_time, color="k", ls=":", lw=1.0)
    top = axes[0]
    if sch.mismatch_time < T:
        top.annotate(
            "mismatch: σ, δ",
            (sch.mismatch_time, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(3, -12),
            textcoords="offset points",
            fontsize=9,
        )
    if sch.adaptation_time < T:
        txt = "adaptation on" if result.adaptation else "adaptation off (--no-adaptation)"
        top.annotate(
            txt,
            (sch.adaptation_time, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(3, -12),
            textcoords="offset points",
            fontsize=9,
        )
    axes[-1].set_xlabel("t [s]")
    axes[-1].set_xlim(t[0], T)
    mode = result.mode + (f" at {result.rate:g} Hz" if result.rate else "")
    fig.suptitle(f"Figure 2 — {sc.name} ({mode})")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_paths(result: Result, path: Path) -> None:
    """The robots' front-point paths, with the desired formation drawn at the end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .model import front_point

    sc = result.scenario
    d_ac = np.array([r.d_ac for r in sc.robots])
    fig, ax = plt.subplots(figsize=(7, 7), constrained_layout=True)
    K = result.q.shape[0]
    r = np.stack([front_point(result.q[k], d_ac) for k in range(K)])  # (K, N, 2)
    for i, spec in enumerate(sc.robots):
        (line,) = ax.plot(r[:, i, 0], r[:, i, 1], lw=1.0, label=spec.name)
        ax.plot(r[0, i, 0], r[0, i, 1], "o", color=line.get_color(), ms=5)
        ax.plot(r[-1, i, 0], r[-1, i, 1], "s", color=line.get_color(), ms=6)
    desired = sc.graph.desired_positions() + r[-1].mean(axis=0)
    for a, b in zip(sc.graph.positive, sc.graph.negative, strict=True):
        ax.plot(*zip(desired[a], desired[b], strict=True), color="0.5", ls="--", lw=0.8)
    ax.plot(desired[:, 0], desired[:, 1], "x", color="k", ms=9, label="desired formation (end)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"Front-point paths — {sc.name} (o start, □ end)")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(result: Result, out_dir: str | Path, paths: bool = False) -> dict:
    """Write ``timeseries.csv``, ``metrics.json``, ``figure2.png`` (and ``paths.png``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_timeseries(result, out / "timeseries.csv")
    m = metrics(result)
    (out / "metrics.json").write_text(json.dumps(m, indent=2, default=_clean) + "\n")
    plot_figure2(result, out / "figure2.png")
    if paths:
        plot_paths(result, out / "paths.png")
    return m
