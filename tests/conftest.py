"""Shared fixtures. Tests that read ../shared/data skip with the reason when it, or the part of
it they read, is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("GREENHOUSE_SHARED", REPO.parent / "shared")) / "data"


class SharedData(type(Path())):
    """A path in the shared data folder: ``shared_data / "cwfid"`` skips the test when that
    file or folder is absent, so a partial copy of the folder skips what it lacks."""

    def __truediv__(self, name: str) -> SharedData:
        path = super().__truediv__(name)
        if not path.exists():
            pytest.skip(f"{path} is absent from the real data folder (a partial copy of {SHARED_DATA})")
        return path


@pytest.fixture(scope="session")
def shared_data() -> SharedData:
    """``../shared/data`` (real recorded data), or skip when this clone has none."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent (only in the project workplace)")
    return SharedData(SHARED_DATA)
