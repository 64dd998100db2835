"""The claim audit's integration (issue 17 items 3-4): the contingency sampler
(``reports/contingency.py``), the writer keeping the law keys, the claim-audit
script leaving ``examples/`` alone, and the outcome-map grid.
"""

from __future__ import annotations

import importlib.util
import re
import sys
import tomllib
from pathlib import Path

import pytest

import fsmc_sym
from tuning.audit import plot_outcome_maps
from tuning.search import Candidate
from tuning.space import default_space
from tuning.writer import design_to_toml

ROOT = Path(__file__).resolve().parent.parent


def _contingency():
    spec = importlib.util.spec_from_file_location("contingency", ROOT / "reports" /
                                                  "contingency.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["contingency"] = mod
    spec.loader.exec_module(mod)
    return mod


# ---------------------------------------------------------------------------
# writer: the law keys survive (best.toml of a law = "gao" tune stays gao)
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("path", sorted((ROOT / "examples").glob("tuned_*.toml")),
                         ids=lambda p: p.name)
def test_writer_round_trips_tuned_examples(path):
    d = fsmc_sym.load_design(path)
    d2 = fsmc_sym.design_from_dict(tomllib.loads(design_to_toml(d)), source="x")
    assert d2.to_dict() == d.to_dict()
    assert d2.hash() == d.hash()
    assert [s.law for s in d2.subsystems] == [s.law for s in d.subsystems]
    assert d2.input_gain == d.input_gain


def test_writer_keeps_gao_keys_and_certificate():
    raw = tomllib.loads((ROOT / "examples" / "tuned_paper_numerical_cube_gao.toml").read_text())
    raw["certificate"] = {"steps": 300, "seconds": 5.0}
    raw["subsystems"][0]["leakage"] = 0.001
    d = fsmc_sym.design_from_dict(raw, source="x")
    text = design_to_toml(d)
    back = tomllib.loads(text)
    assert back["input_gain"] == [[1.1, 0.0], [0.0, 1.3]]
    assert [s["law"] for s in back["subsystems"]] == ["gao", "gao"]
    assert back["subsystems"][0]["leakage"] == 0.001
    assert back["subsystems"][1]["nominal"] == [1.0, 0.0]
    assert back["certificate"] == {"steps": 300, "seconds": 5.0}
    assert fsmc_sym.design_from_dict(back, source="y").hash() == d.hash()


# ---------------------------------------------------------------------------
# claim_audit.sh never deletes or overwrites a committed example
# ---------------------------------------------------------------------------

def test_claim_audit_script_does_not_touch_examples():
    code = [ln for ln in (ROOT / "reports" / "claim_audit.sh").read_text().splitlines()
            if not ln.lstrip().startswith("#")]
    writes = re.compile(r"\b(rm|cp|mv|gzip|tee|sed -i)\b|>")
    examples = re.compile(r"""(^|[\s"'=])(\./)?examples/""")  # not .../counterexamples/
    bad = [ln for ln in code if examples.search(ln) and writes.search(ln)
           and "local src=" not in ln]
    assert bad == []
    # the tuned designs and counterexamples go under reports/claim_audit/ only
    text = "\n".join(code)
    assert '"$root/tuned/tuned_$name.toml"' in text
    assert '"$root/counterexamples/counterexample_theorem1_$name.toml"' in text


# ---------------------------------------------------------------------------
# the outcome maps are a grid, not a strip
# ---------------------------------------------------------------------------

def test_outcome_maps_grid():
    d = fsmc_sym.load_design(ROOT / "examples" / "tuned_paper_numerical_cube.toml")
    space = default_space(d)
    cands = []
    for j in range(16):
        params = {r.key: r.lo + (r.hi - r.lo) * ((j * 7 + k) % 16) / 15
                  for k, r in enumerate(space.ranges)}
        cands.append(Candidate(j, str(j), "sat", params, {"gain_16": j % 2 == 0},
                               {"outcome": ("converged", "bounded", "diverged")[j % 3]},
                               [], {}, 0.0))
    fig = plot_outcome_maps(cands, space, d.m, bbar={1: (1.4, 1.0), 2: (1.6, 1.0)})
    axes = fig.axes
    cols = {round(ax.get_subplotspec().colspan.start) for ax in axes}
    rows = {round(ax.get_subplotspec().rowspan.start) for ax in axes}
    assert len(axes) == 16 and len(cols) == 4 and len(rows) == 4
    w, h = fig.get_size_inches()
    assert w / h < 1.5
    assert len(fig.legends) == 1


# ---------------------------------------------------------------------------
# reports/contingency.py
# ---------------------------------------------------------------------------

def test_sampling_is_seeded_in_range_and_written_decimals():
    c = _contingency()
    a, b = c.sample_params(50, 3), c.sample_params(50, 3)
    assert a == b and a != c.sample_params(50, 4)
    for p in a:
        for name, (lo, hi, _) in c.RANGES.items():
            assert lo * 0.9995 <= p[name] <= hi * 1.0005
            assert p[name] == float(f"{p[name]:.4g}")
        assert (p["switching"], p["boundary_layer"]) in c.SWITCHINGS


def _row(c, outcome, g16, reach, cert, long_run=None):
    return c.Row(0, {"switching": "sat", "boundary_layer": 0.1}, outcome, 0.0,
                 {"gain_16": g16, "reaching_condition": reach,
                  "closed_loop_certificate": cert}, long_run=long_run)


def test_summary_precision_recall_and_soundness_flag():
    c = _contingency()
    rows = [_row(c, "converged", "PASS", "FAIL", "PASS"),
            _row(c, "converged", "FAIL", "FAIL", "UNDECIDED"),
            _row(c, "diverged", "PASS", "PASS", "FAIL"),
            _row(c, "bounded", "PASS", "PASS", "PASS",
                 long_run={"steps": 1000, "outcome": "converged", "tail_max": 0.0})]
    s = c.summarize(rows)
    g = s["checks"]["gain_16"]
    assert g["table"]["PASS"] == {"converged": 1, "bounded": 1, "diverged": 1}
    assert g["precision"] == pytest.approx(1 / 3) and g["recall"] == pytest.approx(1 / 2)
    assert s["checks"]["reaching_condition"]["precision"] == 0.0
    assert s["checks"]["closed_loop_certificate"]["precision"] == pytest.approx(1 / 2)
    assert s["certified_not_converged"] == [] and len(s["certified_converged_only_after_steps"]) \
        == 1
    rows.append(_row(c, "diverged", "PASS", "PASS", "PASS",
                     long_run={"steps": 1000, "outcome": "diverged", "tail_max": None}))
    s = c.summarize(rows)
    assert len(s["certified_not_converged"]) == 1
    assert "SOUNDNESS BUG" in c.markdown(s, "cmd", 1.0)
    late = _row(c, "bounded", "PASS", "PASS", "FAIL",
                long_run={"steps": 1000, "outcome": "diverged", "tail_max": None})
    never = _row(c, "bounded", "PASS", "PASS", "FAIL",
                 long_run={"steps": 1000, "outcome": "bounded", "tail_max": 0.5})
    s = c.summarize([*rows[:-1], late, never])
    assert len(s["refuted_diverged_only_after_steps"]) == 1
    assert len(s["refuted_not_diverged"]) == 1 and s["certified_not_converged"] == []
    assert "SOUNDNESS BUG" in c.markdown(s, "cmd", 1.0)


def test_evaluate_known_designs():
    c = _contingency()
    good = {"k1": 0.1, "k2": 0.5, "alpha": 0.01, "beta": 0.9, "g": 10.0, "switching": "sat",
            "boundary_layer": 0.1}  # examples/certified_paper_numerical_cube.toml
    r = c.evaluate((0, good, 200))
    assert r.outcome == "converged" and r.verdicts["closed_loop_certificate"] == "PASS"
    assert r.verdicts["gain_16"] == "PASS"
    sign = dict(good, switching="sign", boundary_layer=None)
    r = c.evaluate((1, sign, 50))
    assert r.verdicts["closed_loop_certificate"] != "PASS"  # sign: UNDECIDED by design


def test_bad_flags_exit_2(capsys):
    c = _contingency()
    with pytest.raises(SystemExit) as ex:
        c.main(["--count", "0"])
    assert ex.value.code == 2
    assert "--count must be an integer >= 1, got 0" in capsys.readouterr().err
