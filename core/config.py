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
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), cfg)
        return OmegaConf.to_object(merged)  # type: ignore[return-value]
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        raise ConfigError(f"{key}: {err.msg}" if key else str(err)) from None


def to_plain(obj: Any) -> Any:
    """A typed config as plain containers, for saving beside outputs."""
    return OmegaConf.to_container(OmegaConf.structured(obj), resolve=True)
