import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
sys.path.insert(0, str(Path(__file__).parent))


def shared_data(rel: str) -> Path:
    """A file under ../shared/data, or skip the test where that folder is absent (a user's clone)."""
    p = SHARED_DATA / rel
    if not p.exists():
        pytest.skip(f"shared data {rel} not present (../shared/data is only in the project workspace)")
    return p
