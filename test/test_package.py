"""Packaging: colcon sees an ament_python package, builds it, and the installed executables
resolve through the ament index exactly as `ros2 run formation_control <exe>` would."""

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = "formation_control"
EXECUTABLES = [
    "formation_sim",
    "formation_analyze",
    "formation_demo",
    "formation_robot",
    "formation_exosystem",
    "formation_supervisor",
    "formation_recorder",
]


def _colcon():
    exe = Path(sys.executable).with_name("colcon")
    if exe.exists():
        return str(exe)
    found = shutil.which("colcon")
    if found is None:
        pytest.skip("colcon is not installed")
    return found


def _clean_env():
    """The caller's environment without any sourced ROS/colcon workspace."""
    env = dict(os.environ)
    for key in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "PYTHONPATH", "CMAKE_PREFIX_PATH"):
        env.pop(key, None)
    return env


def _in_workspace(install, script):
    """Run a bash snippet after sourcing `<install>/setup.bash`."""
    return subprocess.run(
        ["bash", "-c", f'source "{install}/setup.bash" && {script}'],
        env=_clean_env(),
        cwd=install.parent,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    """A plain (non-symlink) colcon build of the package into a temporary workspace."""
    ws = tmp_path_factory.mktemp("colcon_ws")
    cmd = [
        _colcon(),
        "--log-base", str(ws / "log"),
        "build",
        "--base-paths", str(REPO / "src"),
        "--build-base", str(ws / "build"),
        "--install-base", str(ws / "install"),
        "--packages-select", PKG,
        "--event-handlers", "console_direct+", "summary-", "status-",
    ]  # fmt: skip
    proc = subprocess.run(
        cmd, cwd=ws, env=_clean_env(), capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout}\n{proc.stderr}"
    return ws / "install"


def test_colcon_lists_ament_python_package():
    proc = subprocess.run(
        [_colcon(), "list", "--base-paths", str(REPO / "src")],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    lines = [line.split() for line in proc.stdout.splitlines() if line.strip()]
    assert [PKG, "src/formation_control", "(ros.ament_python)"] in [
        [name, os.path.relpath(path, REPO), kind] for name, path, kind in lines
    ], proc.stdout


def test_build_installs_executables_and_index(install):
    prefix = install / PKG
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / PKG
    assert marker.is_file()
    assert (prefix / "share" / PKG / "package.xml").is_file()
    assert (prefix / "share" / PKG / "launch" / "formation.launch.py").is_file()
    for yaml_file in (REPO / "config").glob("*.yaml"):
        assert (prefix / "share" / PKG / "config" / yaml_file.name).is_file(), yaml_file.name
    # the Fast DDS profile every executable loads travels with the Python package
    profiles = list(
        prefix.glob("lib/python3*/site-packages/formation_control/nodes/fastdds_profile.xml")
    )
    assert len(profiles) == 1, list(prefix.glob("lib/python3*/site-packages/formation_control/*"))
    for name in EXECUTABLES:
        exe = prefix / "lib" / PKG / name
        assert exe.is_file(), name
        assert exe.stat().st_mode & stat.S_IXUSR, f"{name} is not executable"
        shebang = exe.read_text().splitlines()[0]
        assert shebang.startswith("#!"), shebang
        assert os.access(shebang[2:].split()[0], os.X_OK), shebang


def test_ros2_run_resolution_and_help(install):
    # `ros2 run pkg exe` = <get_package_prefix(pkg)>/lib/<pkg>/<exe>
    resolve = (
        f'"{sys.executable}" -c "from ament_index_python.packages import get_package_prefix; '
        f"print(get_package_prefix('{PKG}'))\""
    )
    proc = _in_workspace(install, resolve)
    assert proc.returncode == 0, proc.stderr
    prefix = Path(proc.stdout.strip().splitlines()[-1])
    assert prefix.resolve() == (install / PKG).resolve()

    exe = prefix / "lib" / PKG / "formation_sim"
    proc = _in_workspace(install, f'"{exe}" --help')
    assert proc.returncode == 0, f"{exe} --help failed:\n{proc.stdout}\n{proc.stderr}"
    assert "usage" in proc.stdout.lower(), proc.stdout
