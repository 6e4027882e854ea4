"""Typed configs: Hydra composes YAML, a dataclass schema checks types and values.

Every entry point declares a dataclass schema; ``to_typed`` turns the composed config into
that dataclass, which runs each ``__post_init__``. Validation failures raise ``ConfigError``
naming the key, so a bad value stops a run at start-up, before any work is done.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

T = TypeVar("T")

#: The Hydra config folder, absolute, so that entry points find it however they are started
#: (``python train.py``, ``python -m planning``, or an installed ``greenhouse-*`` script).
CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")


class ConfigError(ValueError):
    """A config value is invalid; the message names the key."""


def require(condition: bool, key: str, message: str) -> None:
    """Raise ``ConfigError("key: message")`` unless ``condition`` holds."""
    if not condition:
        raise ConfigError(f"{key}: {message}")


def to_typed(cfg: DictConfig | dict, schema: type[T]) -> T:
    """Merge ``cfg`` onto ``schema`` and instantiate it (type checks plus ``__post_init__``)."""
    merged = None
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), cfg)
        return OmegaConf.to_object(merged)  # type: ignore[return-value]
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        text = omegaconf_message(err)
        raise ConfigError(f"{key}: {text}" if key else text) from None
    except ConfigError as err:  # a nested schema's check names its key from its own name
        if merged is None:
            raise
        raise ConfigError(_keyed_where_given(merged, str(err))) from None


def _keyed_where_given(merged: DictConfig, text: str) -> str:
    """``text`` ("greenhouse.growth_stage: ...", raised by a nested dataclass's check) with the
    key as the user gives it ("truth.growth_stage: ..."): the deepest node whose own check
    raises the same message names the key."""
    key, sep, rest = text.partition(": ")
    leaf = key.rsplit(".", 1)[-1]
    found = None

    def visit(node: DictConfig, path: str) -> None:
        nonlocal found
        for name in node:
            child = node._get_node(name)
            if not isinstance(child, DictConfig) or child._is_none() or child._is_missing():
                continue
            sub_path = f"{path}.{name}" if path else str(name)
            if leaf in child and OmegaConf.get_type(child) not in (dict, None):
                try:
                    OmegaConf.to_object(child)
                except ConfigError as err:
                    if str(err) == text:
                        found = sub_path
                except Exception:
                    pass
            visit(child, sub_path)

    visit(merged, "")
    return f"{found}.{leaf}{sep}{rest}" if found and sep else text


def omegaconf_message(err: Exception) -> str:
    """An OmegaConf error's message without the indented details it appends (``full_key: ...``,
    ``object_type=...``)."""
    text = str(getattr(err, "msg", None) or err)
    return " ".join(line.strip() for line in text.splitlines() if line.strip() and not line[0].isspace())


def to_plain(obj: Any) -> Any:
    """A typed config as plain containers, for saving beside outputs."""
    return OmegaConf.to_container(OmegaConf.structured(obj), resolve=True)
