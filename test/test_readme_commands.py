"""Every command in the README runs as written, in the project's environment (.venv).

The README's shell blocks (```bash / sh / shell / console) are read from README.md itself; each
command (a line, comments removed) is either run by a test below, in a temporary folder laid out as
the README describes it, or listed in `NOT_RUN` with the reason it cannot run here. A new README
command that is neither makes `test_every_readme_command_is_run_or_listed` fail, and so does a
listed command the README no longer has. The `rll` command table is checked too: each row's
subcommand exists with the options and choices the row names, and `rll config dump NODE` runs
for each node it lists.

There is no `ros2` CLI where ROS 2 comes from pip: the blocks run with a `ros2` shell function that
does the `pkg prefix` and `run` lookups through the ament index (test/tools/ros2_lookup.py; it
resolves `<prefix>/lib/PKG/EXE` and checks the params files and `-p` names, it does not start the
nodes: test/test_colcon_build.py starts the tracker from such a workspace).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest
from conftest import REPO, TOOLS, require_oxford
from packaging.requirements import Requirement

README = REPO / "README.md"
VENV_BIN = Path(sys.executable).parent
SHELL_LANGS = ("bash", "sh", "shell", "console")

# Commands that do not run here, with the reason; each must still be in the README.
NOT_RUN = {
    "make demo": "minutes of simulation and live nodes: the heavy tier runs the demo path (test/test_end_to_end.py)",
    "make test": "the fast test tier itself, this test among it",
    "pip install -r radar_lidar_loc/requirements-dev.txt":
        "would install into the environment the tests run in; `test_the_environment_has_what_requirements_dev_installs` "
        "checks that every requirement is installed here at a version it allows",
    "rll convert oxford /data/oxford/2019-01-10-11-46-21-radar-oxford-10k --out sessions/oxford_map":
        "a full Oxford sequence is not on this machine: the same command runs on the sample (the next block)",
    "rll build-map sessions/oxford_map --out maps/oxford": "needs the full sequence's session; runs on the sample",
    "rll eval tracking --map maps/oxford --query sessions/oxford_query --json runs/track.json --tum runs/track.tum":
        "needs the full sequence's map and a query session; runs on the sample",
    "python -m radar_lidar_loc.evaluation.real_data":
        "18 tracking runs (3 odometry settings x 2 initial poses x 3 methods): the heavy tier runs it "
        "(test/test_real_data.py::test_whole_method_on_the_real_sample_in_three_odometry_settings)",
    # "Training at scale"
    "torchrun --nproc-per-node 1 -m radar_lidar_loc.cli train tracking --device cuda --out runs/tracking.pt":
        "no GPU here (CPU-only torch); the same trainer runs on the CPU in test/test_training_scale.py",
    "torchrun --nproc-per-node 4 -m radar_lidar_loc.cli train tracking --device cuda --out runs/tracking.pt":
        "needs 4 GPUs; two CPU ranks under torchrun run in test/test_training_scale.py (heavy tier)",
    "torchrun --nnodes 2 --nproc-per-node 8 --rdzv-backend c10d --rdzv-endpoint node0:29400 --rdzv-id rll-pr-1 "
    "-m radar_lidar_loc.cli train place-recognition --device cuda --out runs/pr.pt":
        "needs two machines with 8 GPUs each",
    "torchrun --nproc-per-node 2 -m radar_lidar_loc.cli train tracking --device cpu --presets campus --seeds 1 2 "
    "--pairs 32 --val-pairs 4 --epochs 2 --out runs/t2.pt":
        "renders simulated worlds and trains (over a minute beside other jobs): "
        "test/test_training_scale.py::test_torchrun_two_ranks_train_tracking_on_rendered_pairs runs torchrun with "
        "2 CPU ranks on a smaller net (heavy tier); this command's figures are in docs/results.md",
    "rll train tracking --resume runs/tracking.ckpt --epochs 6 --out runs/tracking.pt --force":
        "needs the checkpoint of a full training run; test/test_training_scale.py resumes runs through "
        "`rll train ... --resume`",
}

# Commands with a placeholder, run with it filled in.
FILLED_IN = {
    # The working tree, not HEAD: what a checkout of this commit holds (CI runs on a fresh clone).
    "mkdir -p ~/ws/src && cd ~/ws/src && git clone <this repository> radar_lidar_loc":
        'mkdir -p ~/ws/src && cd ~/ws/src && cp -r "$RLL_CHECKOUT" radar_lidar_loc',
}

# The blocks the tests below run, each named by one command in it.
WORKSPACE_BLOCK = "cd ~/ws && colcon build --packages-select radar_lidar_loc"
OWN_DATA_BLOCK = "rll train tracking --help"
OXFORD_BLOCK = "S=../shared/data/oxford-radar-sample"
RUN_BLOCKS = (WORKSPACE_BLOCK, OWN_DATA_BLOCK, OXFORD_BLOCK)

COPY_IGNORE = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "runs", "__pycache__",
                                     "*.egg-info", ".pytest_cache", ".ruff_cache", ".mypy_cache", ".cache")


def shell_blocks(text: str) -> list[list[str]]:
    """The commands of each shell block in `text`, in order: one per line (backslash continuations
    joined), comments and blank lines removed."""
    blocks, current, lang = [], None, ""
    for line in text.splitlines():
        fence = re.match(r"^\s*```(\S*)", line)
        if fence:
            if current is None:
                lang, current = fence.group(1).lower(), []
            else:
                if lang in SHELL_LANGS:
                    blocks.append(_commands(current))
                current = None
            continue
        if current is not None:
            current.append(line)
    assert current is None, "README.md has an unclosed ``` block"
    return blocks


def _commands(lines: list[str]) -> list[str]:
    joined, out = "\n".join(lines).replace("\\\n", " "), []
    for line in joined.splitlines():
        line = line.strip()
        if line.startswith("$ "):
            line = line[2:]
        line = re.sub(r"\s+#.*$", "", line).strip()  # "cmd   # what it does"
        if line and not line.startswith("#"):
            out.append(line)
    return out


def _block(anchor: str) -> list[str]:
    found = [b for b in shell_blocks(README.read_text()) if anchor in b]
    assert len(found) == 1, f"README.md must have one shell block with the command {anchor!r}, found {len(found)}"
    return found[0]


def _script(block: list[str], epilogue: str = "") -> str:
    """A bash script of the block: listed commands become no-ops, placeholders are filled in, and
    `ros2` is the lookup tool."""
    lines = ["set -eo pipefail", f'ros2() {{ "{sys.executable}" "{TOOLS / "ros2_lookup.py"}" "$@"; }}']
    for cmd in block:
        if cmd in NOT_RUN:
            lines.append(f": not run here: {shlex.quote(cmd)}")
            continue
        lines.append(f"echo {shlex.quote('+ ' + cmd)} >&2")
        lines.append(FILLED_IN.get(cmd, cmd))
    return "\n".join(lines) + "\n" + epilogue


def _env(home: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("AMENT_", "COLCON_", "PYTHONPATH"))}
    env.update({"HOME": str(home), "PATH": f"{VENV_BIN}{os.pathsep}{env.get('PATH', '/usr/bin:/bin')}",
                "RLL_TORCH_THREADS": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, **extra)
    return env


def _bash(script: str, cwd: Path, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess:
    res = subprocess.run(["bash", "-c", script], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"a README command failed (rc {res.returncode}):\n{res.stderr[-4000:]}\n{res.stdout[-2000:]}"
    return res


# ------------------------------------------------------------------------------------ coverage
def test_every_readme_command_is_run_or_listed():
    blocks = shell_blocks(README.read_text())
    assert len(blocks) >= 4, "the README's shell blocks were not found: has the fence syntax changed?"
    run = {c for anchor in RUN_BLOCKS for c in _block(anchor)}
    every = [c for b in blocks for c in b]
    unaccounted = [c for c in every if c not in run and c not in NOT_RUN]
    assert not unaccounted, ("README commands neither run by test/test_readme_commands.py nor listed in its NOT_RUN "
                             f"with a reason: {unaccounted}")
    stale = [c for c in (*NOT_RUN, *FILLED_IN) if c not in every]
    assert not stale, f"listed in test/test_readme_commands.py but no longer in the README: {stale}"
    # Python examples: the one test/test_python_api.py runs (the "Python API" section's).
    python_blocks = re.findall(r"^\s*```python\s*$", README.read_text(), flags=re.M)
    assert len(python_blocks) == 1, "a new ```python block in the README: run it in test/test_python_api.py"


def test_shell_blocks_parsing():
    text = "x\n```bash\nmake a   # comment\n# only a comment\nrll b \\\n  --c d\n```\n```\nnot shell\n```\n"
    assert shell_blocks(text) == [["make a", "rll b    --c d"]]


def test_the_environment_has_what_requirements_dev_installs():
    """What `pip install -r requirements-dev.txt` gives (the README's workspace recipe), checked
    without installing: every requirement is installed at a version it allows."""
    problems = []
    for line in (REPO / "requirements-dev.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        req = Requirement(line)
        try:
            version = metadata.version(req.name)
        except metadata.PackageNotFoundError:
            problems.append(f"{req.name} is not installed")
            continue
        if req.specifier and not req.specifier.contains(version, prereleases=True):
            problems.append(f"{req.name} {version} does not satisfy {req.specifier}")
    assert not problems, problems


# ------------------------------------------------------------------------------------ rll
def _rll_table() -> list[str]:
    """The `rll ...` commands of the README's command table (first column)."""
    text = README.read_text()
    section = text.split("## The `rll` command", 1)[1].split("\n## ", 1)[0].split("\n### ", 1)[0]
    cmds = []
    for row in section.splitlines():
        if row.startswith("| `rll"):
            first = row.split(" | ", 1)[0]
            cmds += re.findall(r"`(rll [^`]+)`", first)
    return cmds


def _rll(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / "rll"), *args], capture_output=True, text=True, timeout=timeout,
                          env={"PATH": f"{VENV_BIN}:/usr/bin:/bin", "RLL_TORCH_THREADS": "1"})


def test_rll_command_table_names_real_subcommands_options_and_choices():
    cmds = _rll_table()
    assert len(cmds) >= 10, cmds
    top = _rll("--help")
    assert top.returncode == 0, top.stderr
    for cmd in cmds:
        words = cmd.split()[1:]
        sub = []
        for w in words:  # the subcommand: the leading plain words
            if not re.fullmatch(r"[a-z][a-z-]*", w):
                break
            sub.append(w)
        res = _rll(*sub, "--help")
        assert res.returncode == 0, f"`rll {' '.join(sub)} --help` (README row `{cmd}`): {res.stderr}"
        for opt in re.findall(r"(?<![\w-])(--[a-z][a-z-]*)", cmd):
            assert opt in res.stdout, f"`rll {' '.join(sub)}` has no option {opt} (README row `{cmd}`)"
        for choices in re.findall(r"\{([^}]+)\}", cmd):
            for choice in choices.split(","):
                assert choice in res.stdout, f"`rll {' '.join(sub)}` does not offer {choice!r} (README row `{cmd}`)"


def test_rll_config_dump_runs_for_every_node_the_table_lists():
    row = next(c for c in _rll_table() if c.startswith("rll config dump"))
    nodes = re.search(r"\{([^}]+)\}", row).group(1).split(",")
    assert nodes == ["tracker", "global_localizer", "map_server"], row
    import yaml

    for node in nodes:
        res = _rll("config", "dump", node)
        assert res.returncode == 0, res.stderr
        doc = yaml.safe_load(res.stdout)
        assert isinstance(doc[node]["ros__parameters"], dict) and doc[node]["ros__parameters"], node


def test_own_data_block(tmp_path):
    """The "Your own data" block: its data is not here (listed), `rll train tracking --help` runs."""
    res = _bash(_script(_block(OWN_DATA_BLOCK)), tmp_path, _env(tmp_path), timeout=120)
    assert "usage: rll train tracking" in res.stdout


# ------------------------------------------------------------------------------------ workspace
@pytest.mark.slow
def test_workspace_block_builds_sources_and_finds_the_nodes(tmp_path, ros_env):
    """"Using the package in a full ROS 2 Jazzy workspace", with HOME = a temporary folder: the
    colcon build, `source install/setup.bash`, the `ros2 pkg prefix` / `ros2 run` lookups."""
    checkout = tmp_path / "checkout"
    shutil.copytree(REPO, checkout, ignore=COPY_IGNORE)
    home = tmp_path / "home"
    home.mkdir()
    env = _env(home, RLL_CHECKOUT=str(checkout), ROS_DOMAIN_ID=ros_env["ROS_DOMAIN_ID"])
    env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)  # the block sets it
    epilogue = 'echo "FASTRTPS=$FASTRTPS_DEFAULT_PROFILES_FILE"; echo "CFG=$CFG"; echo "AMENT=$AMENT_PREFIX_PATH"\n'
    res = _bash(_script(_block(WORKSPACE_BLOCK), epilogue), tmp_path, env, timeout=400)
    prefix = home / "ws" / "install" / "radar_lidar_loc"
    values = dict(line.split("=", 1) for line in res.stdout.splitlines() if "=" in line)
    assert str(prefix) in values["AMENT"].split(os.pathsep), "source install/setup.bash did not add the package"
    assert Path(values["FASTRTPS"]) == prefix / "share/radar_lidar_loc/config/fastdds_large_messages.xml"
    assert Path(values["FASTRTPS"]).is_file()
    assert Path(values["CFG"]) == prefix / "share/radar_lidar_loc/config"
    resolved = [Path(line.split(" ", 1)[1]) for line in res.stdout.splitlines() if line.startswith("resolved ")]
    assert resolved == [prefix / "lib/radar_lidar_loc" / exe for exe in ("map_server", "global_localizer", "tracker")]


# ------------------------------------------------------------------------------------ real sample
@pytest.mark.heavy  # ~16 s on the loaded 2-core machine: with the rest of this file past the fast tier's ~30 s
def test_oxford_sample_block_runs_as_written(tmp_path):
    """The real Oxford sample block, from a folder whose ../shared holds the sample (as beside the
    checkout): convert twice, build the map, evaluate tracking."""
    sample = require_oxford()
    (tmp_path / "shared" / "data").mkdir(parents=True)
    (tmp_path / "shared" / "data" / "oxford-radar-sample").symlink_to(sample)
    work = tmp_path / "work"
    work.mkdir()
    res = _bash(_script(_block(OXFORD_BLOCK)), work, _env(tmp_path), timeout=500)
    assert "radar 1.90" in res.stdout, "the README says the converter finds the radar at 1.90 m"
    assert (work / "sessions/oxford_wheel/session.yaml").is_file()
    assert (work / "maps/oxford_sample/map.yaml").is_file()
    doc = json.loads((work / "runs/ox.json").read_text())
    assert doc["frames"] == 11 and doc["methods"]["shared_embedding"]["lost_frames"] == 0, doc
    assert (work / "runs/ox.tum").is_file()
