"""verify(hints=False): the same checks, no gain-synthesis hints (fsmc tune's finalists)."""

from __future__ import annotations

from pathlib import Path

import fsmc_sym as fs
from verification import NO_HINTS, verify
from verification.result import is_wall_time_key

ROOT = Path(__file__).resolve().parent.parent


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if not is_wall_time_key(k)}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def test_hints_false_keeps_every_check_and_drops_only_the_hints():
    d = fs.load_design(ROOT / "examples" / "paper_numerical.toml")
    with_hints, without = verify(d), verify(d, hints=False)
    assert with_hints.exit_code == without.exit_code == 1     # the certificate FAILs
    a = [_strip(c.to_dict()) for c in with_hints.checks]
    b = [_strip(c.to_dict()) for c in without.checks]
    assert a == b
    assert all(h == NO_HINTS for h in without.suggestions.values())
    assert len(without.suggestions) == d.m
    # the default run does compute hints (so the comparison above is not vacuous)
    assert any(h != NO_HINTS for h in with_hints.suggestions.values())


def test_tune_finalists_are_verified_without_hints(monkeypatch):
    import verification
    from tuning.finalists import VerifyCache

    seen = {}

    def fake(design, **kw):
        seen.update(kw)
        return "result"

    monkeypatch.setattr(verification, "verify", fake)
    assert VerifyCache(jobs=1).compute(object()) == "result"
    assert seen == {"hints": False}
