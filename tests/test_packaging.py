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


def test_the_default_task_is_found_from_another_folder(tmp_path, monkeypatch) -> None:
    from planning.task import load_task

    monkeypatch.chdir(tmp_path)
    task = load_task("conf/tasks/paper_system_test.yaml")
    assert [g.bed for g in task.goals] == [5, 15] and task.source.startswith(str(ROOT))
    (tmp_path / "conf" / "tasks").mkdir(parents=True)
    (tmp_path / "conf" / "tasks" / "paper_system_test.yaml").write_text("goals:\n  - {bed: 2}\n")
    # a task of the user's own at that path comes first
    assert [g.bed for g in load_task("conf/tasks/paper_system_test.yaml").goals] == [2]
