"""The soundness campaign of tests/benchmarks/soundness_campaign.py, small: every part must hold."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from tests.helpers import unavailable

pytestmark = pytest.mark.slow(seconds=90)

CAMPAIGN = Path(__file__).parent / "benchmarks" / "soundness_campaign.py"


def test_the_quick_campaign_holds():
    spec = importlib.util.spec_from_file_location("soundness_campaign", CAMPAIGN)
    assert spec is not None and spec.loader is not None
    campaign = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = campaign  # dataclasses look their module up there
    spec.loader.exec_module(campaign)
    parts = campaign.run_campaign(kill_runs=1, fuzz=30, seed=1, quick=True)
    problems = [f"{part.name}: {problem}" for part in parts for problem in part.problems]
    assert not problems, "\n".join(problems)
    assert all(part.tried for part in parts if not part.skipped)
    skipped = [f"{part.name}: {part.skipped}" for part in parts if part.skipped]
    if skipped:
        unavailable("; ".join(skipped))
