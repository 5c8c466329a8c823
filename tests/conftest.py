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


def assert_one_error(result, message: str) -> None:
    """A CLI failure: non-zero exit, exactly one 'Error' line, naming ``message``, no traceback."""
    errors = [ln for ln in result.output.splitlines() if ln.startswith("Error")]
    assert result.exit_code in (1, 2), result.output
    assert "Traceback" not in result.output and len(errors) == 1 and message in errors[0], result.output
