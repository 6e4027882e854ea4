"""Defaults are not defined twice with two values: each entry point's YAML against its schema.

Every entry point reads ``conf/<name>.yaml`` onto a dataclass schema (``core.config.to_typed``).
A key the YAML sets is the value users read in the file; the schema's default is what the
library (tests, ``to_typed`` of a partial dict, a Python caller) gets. Where both name a value
they must be the same one. Group files (``conf/model/*.yaml``, ``conf/rgbd/*.yaml``, ...) are
choices that override the base on purpose and are composed in the tests of each entry point.
"""

from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path

import pytest
import yaml

from core.config import CONF_DIR

# conf/<name>.yaml -> the schema its entry point types it with
ENTRY_POINTS = {
    "plan": "planning.config:PlanConfig",
    "cleanup": "planning.cleanup:CleanupCLIConfig",
    "infer_rgbd": "mapping.config:InferRGBDConfig",
    "train": "engine.config:TrainConfig",
    "evaluate": "evaluation.pipeline:EvaluateConfig",
    "export": "deploy.pipeline:ExportConfig",
    "demo": "demo.config:DemoConfig",
    "synthetic": "datasets.synthetic.cli:SyntheticCLIConfig",
}


def _schema(path: str) -> type:
    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


def _mismatches(values: dict, default: object, prefix: str = "") -> list[str]:
    """Keys of the YAML ``values`` whose value differs from the schema instance ``default``'s,
    or that the schema does not have."""
    out = []
    for key, value in values.items():
        where = f"{prefix}{key}"
        if not dataclasses.is_dataclass(default) or key not in {f.name for f in dataclasses.fields(default)}:
            out.append(f"{where}: not in the schema")
            continue
        ours = getattr(default, key)
        if isinstance(value, dict) and dataclasses.is_dataclass(ours):
            out += _mismatches(value, ours, f"{where}.")
        elif isinstance(value, str) and value.startswith("${"):
            continue  # an interpolation (a run folder, another key): resolved at run time
        elif value != ours:
            out.append(f"{where}: YAML {value!r}, schema {ours!r}")
    return out


@pytest.mark.parametrize("name", sorted(ENTRY_POINTS))
def test_the_yaml_and_the_schema_give_one_value_for_every_key(name: str) -> None:
    values = yaml.safe_load((Path(CONF_DIR) / f"{name}.yaml").read_text())
    values = {k: v for k, v in values.items() if k not in ("defaults", "hydra")}
    assert _mismatches(values, _schema(ENTRY_POINTS[name])()) == []


def test_the_robot_schema_default_is_the_papers_profile() -> None:
    from planning.config import RobotConfig, robot_profile

    assert robot_profile("paper") == RobotConfig()
