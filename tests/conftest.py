"""Shared fixtures. Tests that read ../shared/data skip with the reason when it, or the part of
it they read, is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

# The tests run tiny models, where intra-op threads only contend: on this loaded 2-core machine
# a one-batch overfit took 164 s with torch's default threads and 7 s with one. Commands the
# tests start get the same through OMP_NUM_THREADS; a test that needs more threads sets them.
os.environ.setdefault("OMP_NUM_THREADS", "1")
torch.set_num_threads(1)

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
