"""The project installs (pip install -e .): its entry points resolve and find conf/ from anywhere."""

from __future__ import annotations

import importlib
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_entry_point_resolves_to_a_callable() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    scripts = project["project"]["scripts"]
    assert {"greenhouse-train", "greenhouse-plan", "greenhouse-cleanup", "greenhouse-demo"} <= set(scripts)
    for name, target in scripts.items():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func)), name
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert project["tool"]["setuptools"]["dynamic"]["dependencies"]["file"] == ["requirements.txt"]


def test_an_entry_point_finds_its_config_from_another_folder(tmp_path) -> None:
    # what an installed greenhouse-plan script does: import the module and call its main
    code = ("import sys; sys.argv = ['greenhouse-plan', '--cfg', 'job']; "
            "from planning.__main__ import main; main()")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    assert "width_m: 1.35" in done.stdout and "task: conf/tasks/paper_system_test.yaml" in done.stdout
