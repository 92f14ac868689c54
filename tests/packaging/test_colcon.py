"""docs/install.md's colcon recipe builds both packages, and a node runs from the install space.

The recipe block of docs/install.md is run as written in a temporary workspace, with three
substitutions for what this machine lacks: the ROS 2 Jazzy install it sources is a virtual
environment with the PyPI Jazzy wheels, colcon and setuptools 68.1.2 (``colcon_env``); the
repository it clones is a snapshot of this working tree (a real ``git clone`` of it); its
``rosdep install`` line is skipped (no rosdep database offline; test_package_xml.py checks what
rosdep would read). Then, with ``install/setup.bash`` sourced, ``ros2 run ros2_pilco plant``
(a shell function that does what ``ros2 run`` does) starts the plant from the install space and
a test subscriber receives its ``joint_states`` over DDS.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from sensor_msgs.msg import JointState

from ros2_pilco.nodes import conversions as conv
from tests.packaging import colcon_env
from tests.ros.harness import NodeProcess

pytestmark = [pytest.mark.slow, pytest.mark.ros]

ROOT = Path(__file__).resolve().parents[2]
INSTALL_DOC = ROOT / "docs" / "install.md"

#: `ros2 run <package> <executable> [args]` without the ros2 CLI (not on PyPI): find the package's
#: prefix in the ament index on AMENT_PREFIX_PATH and exec <prefix>/lib/<package>/<executable>.
ROS2_RUN = r'''
ros2() {
  [[ "$1" == run ]] || { echo "this stand-in knows only 'ros2 run'" >&2; return 2; }
  local pkg=$2 exe=$3 prefix
  shift 3
  IFS=: read -ra prefixes <<< "$AMENT_PREFIX_PATH"
  for prefix in "${prefixes[@]}"; do
    if [[ -f "$prefix/share/ament_index/resource_index/packages/$pkg" ]]; then
      [[ -x "$prefix/lib/$pkg/$exe" ]] || { echo "no executable $exe in $prefix/lib/$pkg" >&2; return 1; }
      exec "$prefix/lib/$pkg/$exe" "$@"
    fi
  done
  echo "package '$pkg' not found" >&2
  return 1
}
'''


def recipe() -> list[str]:
    """The commands of the recipe block of docs/install.md."""
    text = INSTALL_DOC.read_text()
    m = re.search(r"<!-- recipe[^>]*-->\s*```bash\n(.*?)```\s*<!-- end recipe -->", text, re.S)
    assert m, "docs/install.md has no recipe block"
    return [line.strip() for line in m.group(1).splitlines() if line.strip() and not line.strip().startswith("#")]


def snapshot(dest: Path) -> Path:
    """A git repository holding this working tree's files (tracked and new, not ignored)."""
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for name in filter(None, files):
        src = ROOT / name
        if src.is_file() or src.is_symlink():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name, follow_symlinks=False)
    git = ["git", "-c", "user.name=test", "-c", "user.email=test@invalid", "-c", "commit.gpgsign=false"]
    for cmd in (["init", "-q"], ["add", "-A"], ["commit", "-q", "-m", "snapshot"]):
        subprocess.run(git + cmd, cwd=dest, check=True, capture_output=True)
    return dest


def as_run_here(commands: list[str], *, ros_venv: Path, workspace: Path, repo: Path) -> tuple[list[str], list[str]]:
    """The recipe with this machine's substitutions; returns (script lines, skipped commands)."""
    assert commands[0] == "source /opt/ros/jazzy/setup.bash", commands[0]
    lines = [f'source "{ros_venv}/bin/activate"', 'export AMENT_PREFIX_PATH="$VIRTUAL_ENV"']  # the "ROS install"
    skipped = []
    for cmd in commands[1:]:
        cmd = cmd.replace("~/ros2_ws", str(workspace))
        if cmd.startswith("git clone "):
            cmd = re.sub(r"^git clone \S+", f"git clone -q {repo}", cmd)
        elif cmd.startswith("rosdep "):
            skipped.append(cmd)
            continue
        lines.append(cmd)
    return lines, skipped


def bash(lines: list[str], env: dict[str, str], log: Path, timeout: float) -> subprocess.CompletedProcess:
    script = "set -eo pipefail\n" + "\n".join(lines) + "\n"
    with open(log, "w") as out:
        return subprocess.run(["bash", "-c", script], env=env, stdout=out, stderr=subprocess.STDOUT,
                              stdin=subprocess.DEVNULL, timeout=timeout)


def test_the_install_recipe_builds_both_packages_and_a_node_runs_from_the_install_space(ros, tmp_path):
    commands = recipe()
    assert any(c.startswith("colcon build") for c in commands) and "source install/setup.bash" in commands
    t0 = time.monotonic()
    ros_venv, created = colcon_env.ensure()
    workspace = tmp_path / "ros2_ws"
    repo = snapshot(tmp_path / "repo")
    lines, skipped = as_run_here(commands, ros_venv=ros_venv, workspace=workspace, repo=repo)
    assert skipped == ["rosdep install --from-paths src --ignore-src -y"], skipped
    env = dict(colcon_env.clean_environ(), ROS_DOMAIN_ID=ros.env["ROS_DOMAIN_ID"],
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=ros.env["ROS_LOG_DIR"],
               ROS_HOME=ros.env["ROS_HOME"], PYTHONUNBUFFERED="1")
    probe = ['python3 -c "import setuptools; print(\'setuptools\', setuptools.__version__)"',
             'python3 -c "import ros2_pilco, ros2_pilco_msgs.msg; print(\'modules\', ros2_pilco.__file__, '
             'ros2_pilco_msgs.msg.__file__)"',
             'echo "ros2-pilco $(command -v ros2-pilco)"', "ros2-pilco launch --help > /dev/null"]
    t1 = time.monotonic()
    build = bash(lines + probe, env, tmp_path / "recipe.log", timeout=1500)
    build_s = time.monotonic() - t1
    out = (tmp_path / "recipe.log").read_text(errors="replace")
    assert build.returncode == 0, out[-6000:]
    assert "Finished <<< ros2_pilco_msgs" in out and "Finished <<< ros2_pilco [" in out, out[-3000:]
    assert "setuptools 68.1.2" in out, "colcon's Python must run setup.py with Ubuntu 24.04's setuptools"
    install = workspace / "install"
    modules = next(line for line in out.splitlines() if line.startswith("modules ")).split()[1:]
    assert all(Path(m).is_relative_to(install) for m in modules), f"imported from outside the install space: {modules}"
    assert f"ros2-pilco {install}/ros2_pilco/bin/ros2-pilco" in out
    share = install / "ros2_pilco" / "share" / "ros2_pilco"
    assert (share / "launch" / "ros2_pilco.launch.py").is_file() and (share / "package.xml").is_file()
    assert (share / "config" / "pilco.yaml").read_text() == (ROOT / "ros2_pilco" / "config" / "pilco.yaml").read_text()
    for node in ("plant", "controller", "monitor", "learner"):
        assert (install / "ros2_pilco" / "lib" / "ros2_pilco" / node).stat().st_mode & 0o111, node

    # `ros2 run` from a shell that sourced the recipe's environment and install/setup.bash
    run = [*lines[:2], f"cd {workspace}", "source install/setup.bash", ROS2_RUN,
           "ros2 run ros2_pilco plant --ros-args -r __ns:=/pilco -p scenario:=cartpole -p real_time_factor:=5.0"]
    script = tmp_path / "run_plant.sh"
    script.write_text("set -eo pipefail\n" + "\n".join(run) + "\n")
    plant = NodeProcess("plant_from_install", ["bash", str(script)], env, tmp_path / "plant.log").start()
    ros.processes.append(plant)
    t2 = time.monotonic()
    states = ros.subscribe(JointState, "/pilco/joint_states", conv.RECORD_QOS)
    states.wait_for(5, timeout=90)
    first_s = time.monotonic() - t2
    msgs = states.snapshot()
    stamps = [conv.ns_from_stamp(m.header.stamp) for m in msgs]
    assert stamps == sorted(stamps) and len(msgs[-1].position) == 2, plant.output()[-3000:]
    # bash's exec, env's exec of python3 and the wheels' re-exec all keep the pid
    exe = Path(f"/proc/{plant.proc.pid}/cmdline").read_bytes().split(b"\0")
    assert str(install / "ros2_pilco" / "lib" / "ros2_pilco" / "plant").encode() in exe, exe
    assert plant.stop(timeout=30) == 0, plant.output()[-3000:]

    # `colcon build --symlink-install` (setup.py runs in the build directory, which links only
    # setup.py, setup.cfg and the sources): the installed package is the source tree
    relink = [*lines[:2], f"cd {workspace}", "source install/setup.bash",
              "colcon build --symlink-install --base-paths src/ros2_pilco", "source install/setup.bash",
              'python3 -c "import ros2_pilco, os; print(\'linked\', os.path.realpath(ros2_pilco.__file__))"']
    t3 = time.monotonic()
    symlinked = bash(relink, env, tmp_path / "symlink.log", timeout=600)
    relink_s = time.monotonic() - t3
    out = (tmp_path / "symlink.log").read_text(errors="replace")
    assert symlinked.returncode == 0, out[-4000:]
    linked = Path(next(line for line in out.splitlines() if line.startswith("linked ")).split()[1])
    assert linked == (workspace / "src" / "ros2_pilco" / "ros2_pilco" / "__init__.py").resolve(), linked
    assert (install / "ros2_pilco" / "lib" / "ros2_pilco" / "plant").is_symlink()
    print(f"\ncolcon recipe: venv {'created in %.0f s' % created if created else 'reused'}, "
          f"build {build_s:.0f} s, plant's first samples {first_s:.1f} s after start, "
          f"--symlink-install rebuild of ros2_pilco {relink_s:.0f} s, "
          f"total {time.monotonic() - t0:.0f} s")
