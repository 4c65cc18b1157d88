"""The wheel installs what runs: built from the tree, installed into a virtual environment of its own,
``cotrans demo --lockstep`` finds its scenario, plant, profile and URDF there, not in the source tree."""

from __future__ import annotations

import json
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # builds the wheel, a fresh environment with its dependencies, a demo

ROOT = Path(__file__).resolve().parents[2]


def test_the_wheel_carries_the_data_and_runs_a_lockstep_demo_from_a_fresh_environment(tmp_path: Path) -> None:
    # Built from a copy: setuptools builds in the source tree, and its build/ would outlive the test.
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "out", "build", "dist", "*.egg-info",
                                                             "__pycache__", ".pytest_cache", ".hypothesis"))
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path / "dist"), str(src)],
                           capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr[-2000:]
    (wheel,) = (tmp_path / "dist").glob("cotrans-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for data in ("contract/assets/sawyer.urdf", "controller/profiles/paper.toml",
                 "sim_backend/world/plants/realistic.toml", "sim_backend/world/scenarios/push_release.toml"):
        assert data in names, data
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)

    env = tmp_path / "venv"
    subprocess.run([sys._base_executable, "-m", "venv", str(env)], check=True, timeout=120)
    py = env / "bin" / "python"
    new_site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                   capture_output=True, text=True, check=True).stdout.strip())
    # The dependencies come from this environment (installing them again would take minutes and a
    # network); its own site directory is added after the new one, so the wheel's packages win over
    # the editable checkout that this environment points at.
    (new_site / "deps.pth").write_text("".join(f"import site; site.addsitedir({p!r})\n" for p in site.getsitepackages()))
    installed = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                               capture_output=True, text=True, timeout=300)
    assert installed.returncode == 0, installed.stderr[-2000:]

    where = subprocess.run([str(py), "-c", "import bridge, controller, sim_backend; print(bridge.__file__, sim_backend.__file__)"],
                           capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert all(Path(f).is_relative_to(new_site) for f in where.stdout.split()), where.stdout + where.stderr
    out = tmp_path / "out"
    demo = subprocess.run([str(env / "bin" / "cotrans"), "demo", "--lockstep", "--scenario", "push_release",
                           "--out", str(out), "--json", str(out / "r.json")],
                          capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert demo.returncode == 0, demo.stdout[-2000:] + demo.stderr[-2000:]
    result = json.loads((out / "r.json").read_text())
    assert result["scenario"] == "push_release", result.keys()
