"""Scenario files: one YAML document describes robots, graph, formation,
exosystems, gains and schedule for any number of robots (docs/scenario.md).

:func:`load_scenario` validates everything on load and raises
:class:`ScenarioError` whose message is one line naming the offending key.
One cohesive thing, the schema and its validation, hence one module; the
bounded YAML reading (and :class:`ScenarioError`) is :mod:`.scenario_yaml`.
"""

from __future__ import annotations

import ast
import copy
import hashlib
import json
import math
import operator
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .exosystem import ExosystemError, check_assumptions, phi_matrix
from .graph import Graph, GraphError
from .parametrization import Parametrization, make_parametrization
from .sampling import log_every
from .scenario_yaml import MAX_FILE_BYTES, ScenarioError, _short, _yaml_document

__all__ = [
    "Scenario",
    "RobotSpec",
    "ScenarioSchedule",
    "ScenarioError",
    "canonical_scenario",
    "check_run_bounds",
    "load_scenario",
    "scenario_differences",
    "scenario_digest",
    "parse_scenario",
    "parse_scenario_text",
]

SCHEMA = "formation_control/scenario/v1"

# Limits on what a scenario (and the tools' --rate/--duration) may ask for.  They
# keep a hostile or mistyped file from exhausting memory or time before validation
# can say what is wrong; the shipped scenarios are a few kB, 1 kHz, 40 s.
MAX_EXPR_CHARS = 100  # an arithmetic expression such as "pi/2"
MAX_NAME_CHARS = 64  # robot names: topic, node and log-file names stay valid
MAX_RATE = 1e5  # Hz, control and log rates
MAX_DURATION = 1e5  # s, simulated duration and event times
# MAX_FILE_BYTES and MAX_YAML_DEPTH (file size, YAML nesting): .scenario_yaml


# --------------------------------------------------------------------------- specs
@dataclass
class RobotSpec:
    """One robot: nominal model, true mismatch, exosystem, internal model, gains."""

    name: str
    mass: float  # nominal m⁰
    inertia: float  # nominal I⁰
    d_ac: float
    delta: float  # true mismatch from the mismatch time on
    inertia_ratio: float  # κ: I = I⁰ + κ δ
    initial_pose: np.ndarray  # (3,)
    initial_velocity: np.ndarray  # (2,)
    frequencies: np.ndarray  # (k,) nominal f
    sigma: np.ndarray  # (k,) frequency mismatch from the mismatch time on
    bias: bool
    Psi: np.ndarray  # (2, m)
    w0: np.ndarray  # (m,)
    H: np.ndarray  # (m, m)
    N: np.ndarray  # (m, 2)
    K_Z: np.ndarray  # (2, 2)
    Gamma: np.ndarray | None  # (p, p); None: Gamma auto (core/autogain.AutoGain)
    eta0: np.ndarray
    zeta0: np.ndarray
    xi_hat0: np.ndarray
    parametrization: Parametrization = field(repr=False)

    @property
    def dim(self) -> int:
        return int(self.H.shape[0])

    @property
    def M0(self) -> np.ndarray:
        return np.array([self.mass, self.inertia])

    def true_mass(self, mismatched: bool) -> np.ndarray:
        """``(m_i, I_i)``: nominal before the mismatch, ``m⁰ + δ, I⁰ + κδ`` after."""
        dl = self.delta if mismatched else 0.0
        return np.array([self.mass + dl, self.inertia + self.inertia_ratio * dl])

    def true_frequencies(self, mismatched: bool) -> np.ndarray:
        return self.frequencies + (self.sigma if mismatched else 0.0)

    def true_parameters(self, mismatched: bool) -> np.ndarray:
        """The true ``ξ_i`` of the parametrization (zero before the mismatch)."""
        if not mismatched:
            return self.parametrization.true_parameters(0.0, np.zeros_like(self.sigma))
        return self.parametrization.true_parameters(self.delta, self.sigma)


@dataclass
class ScenarioSchedule:
    """The scenario's event times [s] (``schedule:``); a run announces its own
    :class:`formation_control.contract.Schedule` from them."""

    mismatch_time: float
    adaptation_time: float
    duration: float


@dataclass
class Scenario:
    name: str
    description: str
    robots: list[RobotSpec]
    graph: Graph
    lambda_z: float
    parametrization: str
    rate: float
    log_rate: float
    schedule: ScenarioSchedule
    rtol: float
    atol: float
    path: str = ""

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    def robot_index(self, name: str) -> int:
        for i, r in enumerate(self.robots):
            if r.name == name:
                return i
        names = ", ".join(r.name for r in self.robots)
        raise ScenarioError(f"robot_id {name!r} is not in the scenario (robots: {names})")


# ------------------------------------------------------------------ value parsing
_OPS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
    ast.USub: operator.neg,
    ast.UAdd: operator.pos,
}


def _eval_expr(text: str) -> float:
    """Evaluate a tiny arithmetic expression such as ``pi/2`` or ``-pi`` safely."""

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        raise ValueError(text)

    if len(text) > MAX_EXPR_CHARS:
        raise ValueError(text)
    try:
        value = ev(ast.parse(text, mode="eval"))
    except (RecursionError, MemoryError):
        raise ValueError(text) from None
    if not isinstance(value, float):  # e.g. (-8)**(1/3) is complex
        raise ValueError(text)
    return value


def _num(value: Any, key: str) -> float:
    if isinstance(value, bool):
        raise ScenarioError(f"{key}: expected a number (got {value!r})")
    if isinstance(value, (int, float)):
        try:
            x = float(value)
        except OverflowError:  # an integer literal beyond the float range
            raise ScenarioError(
                f"{key}: must be finite (got an integer of {value.bit_length()} bits)"
            ) from None
    elif isinstance(value, str):
        try:
            x = _eval_expr(value)
        except (ValueError, SyntaxError, ZeroDivisionError, OverflowError, TypeError):
            raise ScenarioError(f"{key}: expected a number (got {_short(value)})") from None
    else:
        raise ScenarioError(f"{key}: expected a number (got {value!r})")
    if not math.isfinite(x):
        raise ScenarioError(f"{key}: must be finite (got {value!r})")
    return x


def _bounded(x: float, key: str, upper: float, unit: str) -> float:
    if x > upper:
        raise ScenarioError(f"{key}: must be at most {upper:g} {unit} (got {x:g})")
    return x


def check_run_bounds(rate: float | None = None, duration: float | None = None) -> None:
    """Raise :class:`ScenarioError` if a rate [Hz] or duration [s] is outside the limits.

    The same limits as a scenario's ``controller.rate`` and ``schedule.duration``;
    the tools apply them to their ``--rate``/``--duration`` overrides.
    """
    for value, what, upper, unit in (
        (rate, "rate", MAX_RATE, "Hz"),
        (duration, "duration", MAX_DURATION, "s"),
    ):
        if value is None:
            continue
        if not (math.isfinite(value) and value > 0):
            raise ScenarioError(f"{what}: must be a positive finite number (got {value!r})")
        _bounded(value, what, upper, unit)


def _array(value: Any, key: str, shape: tuple | None = None) -> np.ndarray:
    def conv(v, k):
        if isinstance(v, list):
            return [conv(e, f"{k}[{j}]") for j, e in enumerate(v)]
        return _num(v, k)

    data = conv(value, key)
    try:
        arr = np.array(data, dtype=float)
    except ValueError:
        raise ScenarioError(f"{key}: ragged array") from None
    if shape is not None:
        want = tuple(shape)
        if arr.shape != want:
            raise ScenarioError(f"{key}: expected shape {want} (got {arr.shape})")
    return arr


def _positive(x: float, key: str) -> float:
    if x <= 0:
        raise ScenarioError(f"{key}: must be > 0 (got {x:g})")
    return x


def _pos_def(A: np.ndarray, key: str) -> np.ndarray:
    sym = 0.5 * (A + A.T)
    if np.abs(A - A.T).max() > 1e-12 * max(1.0, np.abs(A).max()):
        raise ScenarioError(f"{key}: must be symmetric")
    if np.linalg.eigvalsh(sym).min() <= 0:
        raise ScenarioError(f"{key}: must be positive definite")
    return sym


def _check_keys(mapping: Any, allowed: set[str], key: str, required: set[str] = frozenset()):
    if not isinstance(mapping, dict):
        raise ScenarioError(
            f"{key or 'scenario'}: expected a mapping (got {type(mapping).__name__})"
        )
    for k in mapping:
        if k not in allowed:
            where = f"{key}.{k}" if key else str(k)
            raise ScenarioError(f"{where}: unknown key (allowed: {', '.join(sorted(allowed))})")
    for k in required:
        if k not in mapping:
            where = f"{key}.{k}" if key else k
            raise ScenarioError(f"{where}: missing required key")


def _merge(base: dict, override: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


ROBOT_KEYS = {
    "name",
    "mass",
    "inertia",
    "d_ac",
    "delta",
    "inertia_ratio",
    "initial_pose",
    "initial_velocity",
    "exosystem",
    "internal_model",
    "gains",
    "initial_state",
}
EXO_KEYS = {"frequencies", "sigma", "bias", "Psi", "w0"}
IM_KEYS = {"H", "N"}
GAIN_KEYS = {"K_Z", "K_Z_nominal_mass_multiple", "Gamma"}
INIT_KEYS = {"eta", "zeta", "xi_hat"}
TOP_KEYS = {
    "schema",
    "name",
    "description",
    "graph",
    "controller",
    "robot_defaults",
    "robots",
    "schedule",
    "simulation",
}


def _gamma(value: Any, gk: str, p: int, parametrization: str) -> np.ndarray:
    """An explicit ``gains.Gamma``: p diagonal entries or a p×p positive definite matrix."""
    G_raw = _array(value, f"{gk}.Gamma")
    if G_raw.ndim == 1:
        if G_raw.shape != (p,):
            raise ScenarioError(
                f"{gk}.Gamma: expected {p} diagonal entries for parametrization "
                f"'{parametrization}' (got {G_raw.shape[0]})"
            )
        G_raw = np.diag(G_raw)
    elif G_raw.shape != (p, p):
        raise ScenarioError(f"{gk}.Gamma: expected shape ({p},) or ({p}, {p}) (got {G_raw.shape})")
    return _pos_def(G_raw, f"{gk}.Gamma")


# ROS 2 name token rules (design "Topic and Service name design"), ASCII only; a robot
# name becomes a namespace, part of node and topic names and of the demo's log files.
_ROS_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


def _robot(raw: dict, idx: int, parametrization: str) -> RobotSpec:
    key = f"robots[{idx}]"
    _check_keys(
        raw,
        ROBOT_KEYS,
        key,
        {"name", "mass", "inertia", "d_ac", "initial_pose", "exosystem", "internal_model", "gains"},
    )
    name = raw["name"]
    if (
        not isinstance(name, str)
        or not _ROS_NAME.match(name)
        or "__" in name
        or len(name) > MAX_NAME_CHARS
    ):
        raise ScenarioError(
            f"{key}.name: must be a ROS name such as robot_1 (ASCII letters, digits and single "
            f"underscores, starting with a letter, at most {MAX_NAME_CHARS} characters; "
            f"got {_short(name)})"
        )
    mass = _positive(_num(raw["mass"], f"{key}.mass"), f"{key}.mass")
    inertia = _positive(_num(raw["inertia"], f"{key}.inertia"), f"{key}.inertia")
    d_ac = _positive(_num(raw["d_ac"], f"{key}.d_ac"), f"{key}.d_ac")
    delta = _num(raw.get("delta", 0.0), f"{key}.delta")
    kappa = _num(raw.get("inertia_ratio", 0.5), f"{key}.inertia_ratio")
    if mass + delta <= 0:
        raise ScenarioError(f"{key}.delta: true mass m0 + delta must be > 0 (got {mass + delta:g})")
    if inertia + kappa * delta <= 0:
        raise ScenarioError(
            f"{key}.delta: true inertia I0 + inertia_ratio*delta must be > 0 "
            f"(got {inertia + kappa * delta:g})"
        )
    pose = _array(raw["initial_pose"], f"{key}.initial_pose", (3,))
    vel = _array(raw.get("initial_velocity", [0.0, 0.0]), f"{key}.initial_velocity", (2,))

    exo = raw["exosystem"]
    ek = f"{key}.exosystem"
    _check_keys(exo, EXO_KEYS, ek, {"frequencies", "Psi", "w0"})
    freqs = np.atleast_1d(_array(exo["frequencies"], f"{ek}.frequencies"))
    if freqs.ndim != 1 or freqs.size < 1:
        raise ScenarioError(f"{ek}.frequencies: expected a list of k ≥ 1 frequencies")
    for j, f in enumerate(freqs):
        _positive(f, f"{ek}.frequencies[{j}]")
    k = freqs.size
    sigma = np.atleast_1d(_array(exo.get("sigma", [0.0] * k), f"{ek}.sigma"))
    if sigma.shape != (k,):
        raise ScenarioError(f"{ek}.sigma: expected shape ({k},) (got {sigma.shape})")
    for j in range(k):
        if freqs[j] + sigma[j] <= 0:
            raise ScenarioError(f"{ek}.sigma[{j}]: true frequency f + sigma must be > 0")
    bias = exo.get("bias", False)
    if not isinstance(bias, bool):
        raise ScenarioError(f"{ek}.bias: expected true or false (got {bias!r})")
    m = 2 * k + int(bias)
    Psi = _array(exo["Psi"], f"{ek}.Psi", (2, m))
    w0 = _array(exo["w0"], f"{ek}.w0", (m,))

    im = raw["internal_model"]
    ik = f"{key}.internal_model"
    _check_keys(im, IM_KEYS, ik, IM_KEYS)
    H = _array(im["H"], f"{ik}.H", (m, m))
    N = _array(im["N"], f"{ik}.N", (m, 2))
    for f_now, label in ((freqs, "nominal"), (freqs + sigma, "true")):
        try:
            check_assumptions(H, N, phi_matrix(f_now, bias), f"{ik} ({label} frequencies)")
        except ExosystemError as err:
            raise ScenarioError(str(err)) from None
    try:
        param = make_parametrization(parametrization, H, N, Psi, freqs, bias)
    except (ValueError, np.linalg.LinAlgError) as err:
        raise ScenarioError(f"{ek}: {err}") from None
    p = param.size

    gains = raw["gains"]
    gk = f"{key}.gains"
    _check_keys(gains, GAIN_KEYS, gk)
    M0 = np.diag([mass, inertia])
    if ("K_Z" in gains) == ("K_Z_nominal_mass_multiple" in gains):
        raise ScenarioError(f"{gk}: give exactly one of K_Z or K_Z_nominal_mass_multiple")
    if "K_Z" in gains:
        K_Z = _pos_def(_array(gains["K_Z"], f"{gk}.K_Z", (2, 2)), f"{gk}.K_Z")
    else:
        c = _positive(
            _num(gains["K_Z_nominal_mass_multiple"], f"{gk}.K_Z_nominal_mass_multiple"),
            f"{gk}.K_Z_nominal_mass_multiple",
        )
        K_Z = c * M0
    G_spec = gains.get("Gamma", "auto")  # absent means auto (docs/derivation.md, "Γ auto")
    Gamma = None if G_spec == "auto" else _gamma(G_spec, gk, p, parametrization)

    init = raw.get("initial_state", {}) or {}
    nk = f"{key}.initial_state"
    _check_keys(init, INIT_KEYS, nk)
    eta0 = _array(init.get("eta", [0.0] * m), f"{nk}.eta", (m,))
    zeta0 = _array(init.get("zeta", [0.0] * m), f"{nk}.zeta", (m,))
    xi0 = _array(init.get("xi_hat", [0.0] * p), f"{nk}.xi_hat", (p,))
    return RobotSpec(
        name=name,
        mass=mass,
        inertia=inertia,
        d_ac=d_ac,
        delta=delta,
        inertia_ratio=kappa,
        initial_pose=pose,
        initial_velocity=vel,
        frequencies=freqs,
        sigma=sigma,
        bias=bias,
        Psi=Psi,
        w0=w0,
        H=H,
        N=N,
        K_Z=K_Z,
        Gamma=Gamma,
        eta0=eta0,
        zeta0=zeta0,
        xi_hat0=xi0,
        parametrization=param,
    )


def parse_scenario(doc: Any, source: str = "<scenario>") -> Scenario:
    """Validate a parsed YAML document and build the :class:`Scenario`."""
    _check_keys(doc, TOP_KEYS, "", {"graph", "controller", "robots", "schedule"})
    schema = doc.get("schema", SCHEMA)
    if schema != SCHEMA:
        raise ScenarioError(f"schema: unsupported schema {schema!r} (expected {SCHEMA!r})")
    ctrl = doc["controller"]
    _check_keys(ctrl, {"lambda_z", "parametrization", "rate"}, "controller", {"lambda_z"})
    lam = _positive(_num(ctrl["lambda_z"], "controller.lambda_z"), "controller.lambda_z")
    kind = ctrl.get("parametrization", "general")
    if kind not in ("paper", "general"):
        raise ScenarioError(
            f"controller.parametrization: expected 'paper' or 'general' (got {kind!r})"
        )
    rate = _positive(_num(ctrl.get("rate", 1000.0), "controller.rate"), "controller.rate")
    _bounded(rate, "controller.rate", MAX_RATE, "Hz")

    defaults = doc.get("robot_defaults", {}) or {}
    _check_keys(defaults, ROBOT_KEYS - {"name"}, "robot_defaults")
    robots_raw = doc["robots"]
    if not isinstance(robots_raw, list) or len(robots_raw) < 2:
        raise ScenarioError("robots: expected a list of at least 2 robots")
    robots = []
    for i, r in enumerate(robots_raw):
        if not isinstance(r, dict):
            raise ScenarioError(f"robots[{i}]: expected a mapping")
        robots.append(_robot(_merge(defaults, r), i, kind))
    names = [r.name for r in robots]
    if len(set(names)) != len(names):
        raise ScenarioError("robots: robot names must be unique")

    g = doc["graph"]
    _check_keys(g, {"incidence", "z_star"}, "graph", {"incidence", "z_star"})
    B = _array(g["incidence"], "graph.incidence")
    if B.ndim != 2 or B.shape[0] != len(robots):
        raise ScenarioError(
            f"graph.incidence: expected {len(robots)} rows, one per robot (got shape {B.shape})"
        )
    z_star = _array(g["z_star"], "graph.z_star", (B.shape[1], 2))
    try:
        graph = Graph(B, z_star)
    except GraphError as err:
        raise ScenarioError(f"graph: {err}") from None

    sch = doc["schedule"]
    _check_keys(sch, {"mismatch_time", "adaptation_time", "duration"}, "schedule", {"duration"})
    duration = _positive(_num(sch["duration"], "schedule.duration"), "schedule.duration")
    _bounded(duration, "schedule.duration", MAX_DURATION, "s")
    t_mis = _num(sch.get("mismatch_time", duration), "schedule.mismatch_time")
    t_ada = _num(sch.get("adaptation_time", duration), "schedule.adaptation_time")
    if t_mis < 0 or t_ada < 0:
        raise ScenarioError("schedule: event times must be ≥ 0")
    _bounded(t_mis, "schedule.mismatch_time", MAX_DURATION, "s")
    _bounded(t_ada, "schedule.adaptation_time", MAX_DURATION, "s")
    if t_ada < t_mis:
        default = "" if "mismatch_time" in sch else ", the default: the duration"
        raise ScenarioError(
            f"schedule.adaptation_time: must be ≥ schedule.mismatch_time "
            f"(got {t_ada:g} < {t_mis:g}{default})"
        )

    sim = doc.get("simulation", {}) or {}
    _check_keys(sim, {"log_rate", "rtol", "atol"}, "simulation")
    log_rate = _positive(
        _num(sim.get("log_rate", 100.0), "simulation.log_rate"), "simulation.log_rate"
    )
    _bounded(log_rate, "simulation.log_rate", MAX_RATE, "Hz")
    try:
        log_every(rate, log_rate)
    except ValueError as err:
        raise ScenarioError(f"simulation.log_rate: controller.{err}") from None
    rtol = _positive(_num(sim.get("rtol", 1e-9), "simulation.rtol"), "simulation.rtol")
    atol = _positive(_num(sim.get("atol", 1e-12), "simulation.atol"), "simulation.atol")
    name = doc.get("name", Path(source).stem)
    return Scenario(
        name=str(name),
        description=str(doc.get("description", "")),
        robots=robots,
        graph=graph,
        lambda_z=lam,
        parametrization=kind,
        rate=rate,
        log_rate=log_rate,
        schedule=ScenarioSchedule(t_mis, t_ada, duration),
        rtol=rtol,
        atol=atol,
        path=source,
    )


def parse_scenario_text(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate a scenario's YAML text (the file's content, e.g. from a bag)."""
    if len(text.encode("utf-8", "surrogatepass")) > MAX_FILE_BYTES:
        raise ScenarioError(f"{source}: larger than {MAX_FILE_BYTES} bytes")
    doc = _yaml_document(text, source)
    try:
        return parse_scenario(doc, source)
    except ScenarioError as err:
        raise ScenarioError(f"{source}: {err}") from None
    except RecursionError:
        raise ScenarioError(f"{source}: nested too deeply") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read, parse and validate a scenario file; errors are :class:`ScenarioError`.

    Refused before parsing: a directory or missing path, more than
    :data:`MAX_FILE_BYTES`, text that is not UTF-8; while parsing: YAML aliases,
    duplicate keys, nesting deeper than :data:`.scenario_yaml.MAX_YAML_DEPTH`.
    """
    p = Path(path)
    if p.is_dir():
        raise ScenarioError(f"scenario {p} is a directory, not a file")
    if not p.is_file():
        raise ScenarioError(f"scenario file not found: {p}")
    try:
        with p.open("rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as err:
        raise ScenarioError(f"cannot read scenario file {p}: {err.strerror or err}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(
            f"{p}: larger than {MAX_FILE_BYTES} bytes (a scenario is a few kB; limit "
            "formation_control.core.scenario.MAX_FILE_BYTES)"
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        raise ScenarioError(f"{p}: not UTF-8 text (byte {err.start}, line {line})") from None
    return parse_scenario_text(text, str(p))


# ------------------------------------------------------------- canonical form
_ROBOT_FIELDS = (
    ("mass", "mass"),
    ("inertia", "inertia"),
    ("d_ac", "d_ac"),
    ("delta", "delta"),
    ("inertia_ratio", "inertia_ratio"),
    ("initial_pose", "initial_pose"),
    ("initial_velocity", "initial_velocity"),
    ("exosystem.frequencies", "frequencies"),
    ("exosystem.sigma", "sigma"),
    ("exosystem.bias", "bias"),
    ("exosystem.Psi", "Psi"),
    ("exosystem.w0", "w0"),
    ("internal_model.H", "H"),
    ("internal_model.N", "N"),
    ("gains.K_Z", "K_Z"),
    ("gains.Gamma", "Gamma"),
    ("initial_state.eta", "eta0"),
    ("initial_state.zeta", "zeta0"),
    ("initial_state.xi_hat", "xi_hat0"),
)


def _plain(value: Any) -> Any:
    """Numbers and arrays as JSON-exact floats (``-0.0`` as ``0.0``), bools and strings as is,
    ``None`` (``gains.Gamma: auto``) as ``"auto"``."""
    if isinstance(value, (bool, str)):
        return value
    if value is None:
        return "auto"
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()] if value.ndim else float(value) + 0.0
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return float(value) + 0.0


def canonical_scenario(sc: Scenario) -> dict[str, Any]:
    """What a run of ``sc`` depends on, as flat ``{key: value}`` after parsing and defaults.

    Keys name the scenario file's keys (``controller.lambda_z``,
    ``robots.robot_2.gains.K_Z``, ...) with every default and ``robot_defaults``
    applied and every expression evaluated, so two files that describe the same
    run (comments, key order, ``pi/2`` against ``1.5707963267948966``,
    ``K_Z_nominal_mass_multiple: 50`` against the matrix ``K_Z``) have the same
    canonical form.  ``name``, ``description`` and the path are not part of it.
    """
    out: dict[str, Any] = {
        "controller.lambda_z": sc.lambda_z,
        "controller.parametrization": sc.parametrization,
        "controller.rate": sc.rate,
        "simulation.log_rate": sc.log_rate,
        "simulation.rtol": sc.rtol,
        "simulation.atol": sc.atol,
        "schedule.mismatch_time": sc.schedule.mismatch_time,
        "schedule.adaptation_time": sc.schedule.adaptation_time,
        "schedule.duration": sc.schedule.duration,
        "graph.incidence": sc.graph.incidence,
        "graph.z_star": sc.graph.z_star,
        "robots": [r.name for r in sc.robots],
    }
    for r in sc.robots:
        for key, attr in _ROBOT_FIELDS:
            out[f"robots.{r.name}.{key}"] = getattr(r, attr)
    return {k: _plain(v) for k, v in out.items()}


def scenario_digest(sc: Scenario) -> str:
    """SHA-256 (hex) of :func:`canonical_scenario`: equal exactly when the runs are."""
    text = json.dumps(canonical_scenario(sc), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def scenario_differences(a: Scenario, b: Scenario) -> list[str]:
    """The keys of :func:`canonical_scenario` in which ``a`` and ``b`` differ (sorted)."""
    ca, cb = canonical_scenario(a), canonical_scenario(b)
    return sorted(k for k in ca.keys() | cb.keys() if ca.get(k) != cb.get(k))
