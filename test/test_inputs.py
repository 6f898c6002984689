"""Bounded inputs (issue #11, item 4): every bad scenario file, path or number is one
clear error line and a non-zero exit, never a traceback, in ``load_scenario``, the
three CLIs and the node executables."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from formation_control.core import scenario as scn
from formation_control.core.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper_scenario.yaml"
TEXT = PAPER.read_text()


def _edit(old: str, new: str) -> str:
    assert TEXT.count(old) == 1, old
    return TEXT.replace(old, new)


def _robot_name(name: str) -> str:
    return _edit("- name: robot_1\n", f"- name: {name}\n")


# (id, file content (str or bytes), words the error line must contain)
BAD_FILES = [
    (
        "alias-bomb",
        "a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a]\n"
        "c: &c [*b, *b, *b, *b, *b, *b, *b, *b]\ndescription: [*c, *c, *c, *c, *c]\n" + TEXT,
        ["aliases", "line 2"],
    ),
    ("alias-merge", TEXT + "\nextra: &e {a: 1}\nmore:\n  <<: *e\n", ["aliases"]),
    ("duplicate-top-key", TEXT + "\nschedule: {duration: 1.0}\n", ["duplicate key 'schedule'"]),
    (
        "duplicate-nested-key",
        _edit("  duration: 40.0", "  duration: 40.0\n  duration: 41.0"),
        ["duplicate key 'duration'"],
    ),
    ("deep-nesting", "a: " + "[" * 5000 + "]" * 5000 + "\n", ["nested deeper than"]),
    ("not-utf8", TEXT.encode() + b"\n# caf\xe9\n", ["not UTF-8"]),
    ("binary", bytes(range(256)), ["not UTF-8"]),
    ("too-large", TEXT + "#" + "x" * scn.MAX_FILE_BYTES + "\n", ["larger than"]),
    ("huge-int", _edit("lambda_z: 2.0", "lambda_z: " + "9" * 5000), ["digits"]),
    ("int-beyond-float", _edit("lambda_z: 2.0", "lambda_z: " + "9" * 400), ["lambda_z"]),
    ("long-expression", _edit("lambda_z: 2.0", "lambda_z: '" + "1+" * 3000 + "1'"), ["lambda_z"]),
    (
        "deep-expression",
        _edit("lambda_z: 2.0", "lambda_z: '" + "(" * 90 + "1" + ")" * 90 + "'"),
        ["lambda_z"],
    ),
    ("complex-expression", _edit("lambda_z: 2.0", "lambda_z: '(-8)**(1/3)'"), ["lambda_z"]),
    ("pow-overflow", _edit("lambda_z: 2.0", "lambda_z: '10**10**10'"), ["lambda_z"]),
    ("rate-1e12", _edit("rate: 1000.0", "rate: 1.0e12"), ["controller.rate"]),
    ("duration-1e306", _edit("duration: 40.0", "duration: 1.0e306"), ["schedule.duration"]),
    (
        "log-rate-1e9",
        _edit("log_rate: 100.0", "log_rate: 1.0e9"),
        ["simulation.log_rate"],
    ),
    (
        "adaptation-before-mismatch",
        _edit("adaptation_time: 22.0", "adaptation_time: 10.0"),
        ["adaptation_time", "mismatch_time"],
    ),
    ("non-ascii-name", _robot_name("röbot_1"), ["robots[0].name", "ASCII"]),
    ("long-name", _robot_name("robot_" + "x" * 300), ["robots[0].name", "64"]),
    ("double-underscore-name", _robot_name("robot__1"), ["robots[0].name"]),
    ("digit-first-name", _robot_name("'1robot'"), ["robots[0].name"]),
    ("dash-name", _robot_name("robot-1"), ["robots[0].name"]),
    ("not-a-mapping", "- 1\n- 2\n", ["expected a mapping"]),
    ("empty", "", ["empty"]),
    ("broken-yaml", "a: [1, 2\n", ["broken YAML"]),
]


def _write(tmp_path: Path, content) -> Path:
    p = tmp_path / "scenario.yaml"
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8")
    return p


def test_cases_are_real():
    assert all(c[1] for c in BAD_FILES if c[0] != "empty"), "an edit did not apply"
    assert load_scenario(PAPER).n_robots == 4
    assert load_scenario(REPO / "config" / "six_robots_two_harmonics.yaml").n_robots == 6


@pytest.mark.parametrize(
    "content, words", [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES]
)
def test_load_scenario_refuses(tmp_path, content, words):
    path = _write(tmp_path, content)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert "\n" not in msg and len(msg) < 400, msg
    for w in words:
        assert w in msg, msg


def test_alias_bomb_is_refused_fast(tmp_path):
    # ten levels of nine-fold aliases would expand to 9**10 (3.5e9) nodes
    lines = ["l0: &l0 [x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 10):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]")
    path = _write(tmp_path, "\n".join(lines) + "\n" + TEXT)
    with pytest.raises(ScenarioError, match="aliases"):
        load_scenario(path)


def test_anchor_without_alias_and_valid_names_load(tmp_path):
    # an anchor alone expands nothing; ROS-valid names of the maximum length load
    name = "r" + "_1" * ((scn.MAX_NAME_CHARS - 1) // 2)
    text = _robot_name(name).replace("description:", "description: &d", 1)
    assert len(name) <= scn.MAX_NAME_CHARS
    sc = load_scenario(_write(tmp_path, text))
    assert sc.robots[0].name == name


@pytest.mark.parametrize(
    "path, words",
    [("dir", ["is a directory"]), ("missing.yaml", ["not found"])],
    ids=["directory", "missing"],
)
def test_load_scenario_paths(tmp_path, path, words):
    (tmp_path / "dir").mkdir()
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path / path)
    assert all(w in str(info.value) for w in words), str(info.value)


def test_check_run_bounds():
    scn.check_run_bounds(1000.0, 40.0)
    for rate, duration in ((1e12, None), (None, 1e306), (float("nan"), None), (None, -1.0)):
        with pytest.raises(ScenarioError):
            scn.check_run_bounds(rate, duration)


# --------------------------------------------------------------------------- the CLIs
def _one_line(rc: int, err: str, *words: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc != 0, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]


def _cases(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / "dir").mkdir()
    (tmp_path / "file").write_text("x")
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\xff\xfe")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(BAD_FILES[0][1])
    return {"dir": tmp_path / "dir", "file": tmp_path / "file", "bad": bad, "bomb": bomb}


SIM_CASES = [
    (["--scenario", "{dir}", "--out", "{tmp}/o"], ["directory"]),
    (["--scenario", "{tmp}/none.yaml", "--out", "{tmp}/o"], ["not found"]),
    (["--scenario", "{bad}", "--out", "{tmp}/o"], ["UTF-8"]),
    (["--scenario", "{bomb}", "--out", "{tmp}/o"], ["aliases"]),
    (["--scenario", PAPER, "--out", "{file}"], ["--out", "not a directory"]),
    (["--scenario", PAPER, "--out", "{file}/sub"], ["--out", "not a directory"]),
    (["--scenario", PAPER, "--out", "{tmp}/" + "x" * 300], ["--out"]),
    (["--scenario", PAPER, "--out", "{tmp}/o", "--duration", "1e306"], ["duration"]),
    (["--scenario", PAPER, "--out", "{tmp}/o", "--time", "sampled", "--rate", "1e12"], ["rate"]),
    (["--scenario", PAPER, "--out", "{tmp}/o", "--duration", "inf"], ["duration"]),
]
SIM_IDS = [
    "dir",
    "missing",
    "not-utf8",
    "alias",
    "out-file",
    "out-under-file",
    "out-long",
    "duration-1e306",
    "rate-1e12",
    "duration-inf",
]


def _fmt(args, tmp_path, paths):
    return [str(a).format(tmp=tmp_path, **paths) for a in args]


@pytest.mark.parametrize("args, words", SIM_CASES, ids=SIM_IDS)
def test_formation_sim_bad_input(tmp_path, capsys, args, words):
    from formation_control.tools.sim import main

    try:
        rc = main(_fmt(args, tmp_path, _cases(tmp_path)))
    except SystemExit as exc:  # argparse's own errors: usage line + error line
        rc = exc.code
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err and any(w in err for w in words), err
        return
    _one_line(rc, capsys.readouterr().err, *words)
    assert not (tmp_path / "o").exists()


ANALYZE_CASES = [
    (["{tmp}/nothere", "--out", "{tmp}/o"], ["does not exist"]),
    (["{file}", "--out", "{tmp}/o"], ["not a directory"]),
    (["{dir}", "--out", "{tmp}/o"], ["metadata.yaml"]),
    (["{dir}", "--out", "{file}"], ["not a directory"]),
    (["{dir}", "--out", "{tmp}/o", "--scenario", "{bad}"], ["UTF-8"]),
    (["{dir}", "--out", "{tmp}/o", "--scenario", "{dir}"], ["directory"]),
    (["{dir}", "--out", "{tmp}/o", "--scenario", "{bomb}"], ["aliases"]),
]


@pytest.mark.parametrize(
    "args, words",
    ANALYZE_CASES,
    ids=[
        "missing",
        "file",
        "empty-dir",
        "out-file",
        "scenario-not-utf8",
        "scenario-dir",
        "scenario-alias",
    ],
)
def test_formation_analyze_bad_input(tmp_path, capsys, args, words):
    from formation_control.tools.analyze import main

    rc = main(_fmt(args, tmp_path, _cases(tmp_path)))
    _one_line(rc, capsys.readouterr().err, *words)


DEMO_CASES = [
    (["--scenario", "{dir}"], ["directory"]),
    (["--scenario", "{bad}"], ["UTF-8"]),
    (["--scenario", "{bomb}"], ["aliases"]),
    (["--out", "{file}"], ["--out", "not a directory"]),
    (["--out", "{file}/sub"], ["--out", "not a directory"]),
    (["--duration", "1e306"], ["--duration"]),
    (["--rate", "1e12"], ["--rate"]),
]


@pytest.mark.parametrize(
    "args, words",
    DEMO_CASES,
    ids=[
        "scenario-dir",
        "not-utf8",
        "alias",
        "out-file",
        "out-under-file",
        "duration-1e306",
        "rate-1e12",
    ],
)
def test_formation_demo_bad_input(tmp_path, capsys, args, words):
    from formation_control.tools.demo import main

    argv = _fmt(args, tmp_path, _cases(tmp_path))
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "o")]
    rc = main(argv)
    _one_line(rc, capsys.readouterr().err, *words)
    assert rc == 2
    assert not (tmp_path / "o").exists()


def test_formation_demo_names_long_robot_names(tmp_path):
    """The demo crashed with ``OSError: File name too long``; now the scenario is refused."""
    path = _write(tmp_path, _robot_name("robot_" + "x" * 300))
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from formation_control.tools.demo import main; sys.exit(main())",
            "--scenario",
            str(path),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    _one_line(proc.returncode, proc.stderr, "robots[0].name")
    assert proc.returncode == 2


# --------------------------------------------------------------------------- node executables
def _node_cmd(exe: str) -> list[str]:
    found = shutil.which(exe)
    if found:
        return [found]
    module = exe.removeprefix("formation_")
    return [
        sys.executable,
        "-c",
        f"import sys; from formation_control.nodes.{module} import main; sys.exit(main())",
    ]


@pytest.mark.ros
@pytest.mark.parametrize(
    "exe, params, words",
    [
        ("formation_robot", {"scenario": "{bad}", "robot_id": "robot_1"}, ["UTF-8"]),
        ("formation_robot", {"scenario": "{dir}", "robot_id": "robot_1"}, ["directory"]),
        ("formation_exosystem", {"scenario": "{bomb}"}, ["aliases"]),
        ("formation_supervisor", {"scenario": str(PAPER), "duration": "1.0e306"}, ["duration"]),
        ("formation_exosystem", {"scenario": str(PAPER), "rate": "1.0e12"}, ["rate"]),
    ],
    ids=["robot-not-utf8", "robot-dir", "exosystem-alias", "supervisor-duration", "exosystem-rate"],
)
def test_node_executables_bad_input(tmp_path, exe, params, words):
    paths = _cases(tmp_path)
    ros = ["--ros-args"]
    for k, v in params.items():
        ros += ["-p", f"{k}:={v.format(tmp=tmp_path, **paths)}"]
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 50)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    proc = subprocess.run(
        _node_cmd(exe) + ros,
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 2, proc.stderr
    err = "\n".join(ln for ln in proc.stderr.splitlines() if not re.match(r"^\[(INFO|WARN)\]", ln))
    _one_line(proc.returncode, err, exe, *words)
