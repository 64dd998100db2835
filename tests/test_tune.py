"""``fsmc tune`` and the Theorem 1 claim audit (package ``tuning``).

Space validation, the design -> TOML writer (round trip of the design hash,
escaping), the objective's order, reproducibility of the seeded search, the
audit's counts, bad input (exit 2, no traceback) and a small end-to-end tune.
"""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest
from conftest import make_small_design, make_small_design_dict, to_toml
from hypothesis import given, settings
from hypothesis import strategies as st

import fsmc_sym
from fsmc_cli.cli import main
from fsmc_sym.base.errors import DesignError
from tuning import (
    apply_params,
    claim_audit,
    contingency,
    design_to_toml,
    score,
    search,
    space_from_table,
)
from tuning.search import Candidate, decode, population_size
from tuning.space import default_space
from tuning.writer import toml_value

# ---------------------------------------------------------------------------
# space
# ---------------------------------------------------------------------------


def test_space_expands_global_and_per_subsystem_ranges():
    sp = space_from_table({"k1": [0.1, 1.0], "k2[2]": [0.0, 2.0], "beta": [0.1, 0.9],
                           "switching": ["sign", "sat"], "samples": 3}, m=2)
    assert [r.key for r in sp.ranges] == ["k1[1]", "beta[1]", "k1[2]", "k2[2]", "beta[2]"]
    assert sp.switching == ("sign", "sat")
    assert sp.samples == 3
    # a per-subsystem entry overrides the global one
    sp2 = space_from_table({"k1": [0.1, 1.0], "k1[1]": [0.5, 0.6]}, m=2)
    assert [(r.key, r.lo, r.hi) for r in sp2.ranges] == [("k1[1]", 0.5, 0.6),
                                                          ("k1[2]", 0.1, 1.0)]


@pytest.mark.parametrize("table, needle", [
    ({"k1": [1.0, 1.0]}, "tune.k1 must be a range [lo, hi] with lo < hi, got an empty range"),
    ({"k2": [2.0, 1.0]}, "tune.k2 must be a range [lo, hi] with lo < hi, got an inverted"),
    ({"k1": []}, "tune.k1 must be a range [lo, hi] with 2 entries, got 0 entries"),
    ({"k3": [0.0, 1.0]}, "tune.k3 is not a tunable parameter"),
    ({"k2[3]": [0.0, 1.0]}, "tune.k2[3]: subsystem index must be in 1..2, got 3"),
    ({"beta": [0.5, 1.5]}, "tune.beta must lie in the domain (0, 1) of beta"),
    ({"alpha": [0.0, 1.0]}, "tune.alpha must lie in the domain (0, inf]"),
    ({"k1": [0.0, "a"]}, "tune.k1[1] must be a finite number"),
    ({"k1": [0.0, 1.0], "switching": ["sign", "tanh"]}, "tune.switching[1] must be 'sign'"),
    ({"k1": [0.0, 1.0], "samples": 0}, "tune.samples must be an integer >= 1"),
    ({"samples": 4}, "tune gives no parameter range"),
])
def test_space_rejects_bad_tables_naming_the_field(table, needle):
    with pytest.raises(DesignError) as exc:
        space_from_table(table, m=2)
    assert needle in str(exc.value)


def test_design_file_with_bad_tune_table_is_rejected_by_load_design(tmp_path):
    raw = make_small_design_dict()
    raw["tune"] = {"k2": [3.0, 1.0]}
    p = tmp_path / "d.toml"
    p.write_text(to_toml(raw))
    with pytest.raises(DesignError, match=r"tune\.k2 .*inverted"):
        fsmc_sym.load_design(p)
    raw["tune"] = {"k2": [1.0, 3.0]}
    p.write_text(to_toml(raw))
    assert fsmc_sym.load_design(p).name == "small"


def test_default_space_scales_with_bbar(paper_designs):
    d = paper_designs["paper_arm_step"]
    sp = default_space(d)
    k2 = {r.key: r.hi for r in sp.ranges if r.name == "k2"}
    assert k2["k2[1]"] == pytest.approx(1.5 / 0.4 ** 2)
    assert k2["k2[2]"] == pytest.approx(1.5)
    assert sp.dim == 12


# ---------------------------------------------------------------------------
# candidate designs
# ---------------------------------------------------------------------------


def test_apply_params_changes_only_what_is_named():
    d = make_small_design(G=2.0)
    c = apply_params(d, {"k2[1]": 0.7, "G_scale": 3.0, "beta": 0.5})
    assert c.subsystems[0].k2 == 0.7 and c.subsystems[1].k2 == d.subsystems[1].k2
    assert float(c.subsystems[0].G) == 6.0 and float(c.subsystems[1].G) == 6.0
    assert c.subsystems[1].beta == 0.5
    assert d.subsystems[0].k2 == 0.2  # the original is untouched
    with pytest.raises(DesignError, match="unknown tuning parameter 'k9'"):
        apply_params(d, {"k9": 1.0})
    with pytest.raises(DesignError, match=r"subsystems\[1\]\.beta must be in \(0, 1\)"):
        apply_params(d, {"beta[1]": 1.0})


# ---------------------------------------------------------------------------
# writer
# ---------------------------------------------------------------------------


def _roundtrip(d):
    text = design_to_toml(d)
    return fsmc_sym.design_from_dict(tomllib.loads(text), source="x"), text


@pytest.mark.parametrize("kwargs", [
    {},
    {"G": [1.0 + 0.1 * j for j in range(9)], "switching": "sign"},
    {"G": (np.eye(9) * 2 + 0.1 * (np.ones((9, 9)) - np.eye(9))).tolist()},
    {"references": [{"kind": "step", "amplitude": 0.5, "offset": -0.1, "start": 0.3},
                    {"kind": "cosine", "amplitude": 0.2, "omega": 2.0, "phase": 0.1}]},
    {"membership": "triangular", "substeps": 3,
     "top_overrides": {"verification": {"omega_lower": [-1.0, -2.0], "omega_upper": [1, 2],
                                        "u_lower": [-5.0, -5.0], "u_upper": [5.0, 5.0],
                                        "samples": 10, "seed": 3},
                       "codegen": {"prefix": "ctl", "graph": "mx"}}},
])
def test_writer_roundtrip_gives_the_same_hash(kwargs):
    d = make_small_design(**kwargs)
    d2, _ = _roundtrip(d)
    assert d2.hash() == d.hash()


def test_writer_roundtrip_paper_examples(paper_designs):
    for d in paper_designs.values():
        d2, _ = _roundtrip(d)
        assert d2.hash() == d.hash()
        assert d2.description == d.description


def test_writer_keeps_tuned_values_and_theta0_exactly():
    d = make_small_design(top_overrides={"fuzzy": {"theta0": [0.1 * j - 0.3 for j in range(9)],
                                                   "ghat0": -0.0, "phi": [1.0, 0.5]}})
    c = apply_params(d, {"k1[2]": 0.1 + 0.2, "G_scale[1]": 1.0 / 3.0})
    c2, text = _roundtrip(c)
    assert c2.hash() == c.hash()
    assert c2.subsystems[1].k1 == 0.1 + 0.2
    assert "0.30000000000000004" in text


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=40))
def test_writer_escapes_every_string(s):
    assert tomllib.loads(f"x = {toml_value(s)}")["x"] == s


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_writer_floats_roundtrip_bit_exactly(x):
    y = tomllib.loads(f"x = {toml_value(x)}")["x"]
    assert y == x and math.copysign(1.0, y) == math.copysign(1.0, x)


def test_writer_escapes_a_hostile_name_and_description():
    name = 'a"b\\c\n[plant]\nname = "x'
    d = make_small_design(top_overrides={"name": name,
                                         # control characters other than tab and newline
                                         # are refused at load (fsmc_sym.base.limits)
                                         "description": "tab\there\nnew é \"q\" \\ z"})
    d2, text = _roundtrip(d)
    assert d2.name == name and d2.description == d.description
    assert "\n[plant]\nname = \"x" not in text.split("[plant]")[0]


def test_writer_refuses_non_finite_and_python_plants():
    with pytest.raises(DesignError, match="non-finite"):
        toml_value(float("inf"))
    plant = fsmc_sym.chain(0.1, subsystems=2, order=1)
    raw = make_small_design_dict()
    raw["plant"] = plant
    with pytest.raises(DesignError, match="Python object"):
        design_to_toml(fsmc_sym.design_from_dict(raw))


# ---------------------------------------------------------------------------
# objective
# ---------------------------------------------------------------------------


def _mets(outcomes, ise=0.1, chat=0.0, mu=1.0):
    k = len(outcomes)
    return {"outcome": np.array(outcomes), "ise": np.full(k, ise),
            "chattering": np.full(k, chat), "max_u": np.full(k, mu)}


def test_objective_is_lexicographic():
    conv = ["converged"] * 4
    # hypotheses first: 0 failing and all diverged beats 1 failing and all converged
    assert score(0, _mets(["diverged"] * 4)).value < score(1, _mets(conv)).value
    # then the fraction converged, even against a huge ISE
    assert score(0, _mets(conv, ise=1e9)).value < score(
        0, _mets(["converged"] * 3 + ["bounded"], ise=0.0)).value
    # bounded beats diverged at equal convergence
    assert score(0, _mets(["bounded", "converged"])).value < score(
        0, _mets(["diverged", "converged"])).value
    # then ISE, then chattering
    assert score(0, _mets(conv, ise=0.1)).value < score(0, _mets(conv, ise=0.2)).value
    assert score(0, _mets(conv, chat=0.1)).value < score(0, _mets(conv, chat=0.5)).value
    # within one hypothesis count the size of the violation breaks ties, never across counts
    assert score(1, _mets(["diverged"] * 4), violation=0.1).value < score(
        1, _mets(conv), violation=0.5).value < score(2, _mets(conv), violation=0.0).value
    assert score(1, _mets(conv), violation=1e9).value < score(2, _mets(conv)).value
    s = score(2, _mets(["converged", "bounded", "diverged"]))
    assert (s.converged, s.bounded, s.diverged, s.hypotheses_failed) == (1, 1, 1, 2)
    with pytest.raises(ValueError, match="unknown outcome"):
        score(0, _mets(["exploded"]))


# ---------------------------------------------------------------------------
# audit
# ---------------------------------------------------------------------------


def _cand(i, g16, th1, reach, nominal, outcomes):
    hyp = {"gain_16": g16, "theorem1": th1, "reaching": reach, "all": th1 and reach,
           "failed": ([] if g16 else ["gain_16"]) + ([] if reach else ["reaching_condition"]),
           "verdicts": {}, "margins": {"gain_16": 0.1 if g16 else -0.1}}
    return Candidate(i, f"k{i}", "sign", {"k1[1]": 0.1 * i, "k2[1]": 0.2 * i}, hyp,
                     {"outcome": nominal}, list(outcomes), {}, float(i))


def test_audit_counts_the_contingency_table():
    cands = [
        _cand(0, True, True, False, "diverged", ["diverged", "diverged"]),
        _cand(1, True, True, True, "converged", ["converged", "bounded"]),
        _cand(2, False, False, True, "converged", ["converged", "converged"]),
        _cand(3, False, False, False, "bounded", ["bounded", "diverged"]),
        _cand(4, True, False, True, "diverged", ["diverged", "converged"]),
    ]
    a = claim_audit(cands)
    assert a["gain16_x_outcome"] == {
        "(16) holds": {"converged": 1, "bounded": 0, "diverged": 2},
        "(16) fails": {"converged": 1, "bounded": 1, "diverged": 0}}
    assert a["gain16_x_outcome_all_runs"] == {
        "(16) holds": {"converged": 2, "bounded": 1, "diverged": 3},
        "(16) fails": {"converged": 2, "bounded": 1, "diverged": 1}}
    assert a["theorem1_x_outcome"]["every Theorem-1 hypothesis holds"] == {
        "converged": 1, "bounded": 0, "diverged": 1}
    assert a["gain16_reaching_x_outcome"]["(16) holds, reaching fails"] == {
        "converged": 0, "bounded": 0, "diverged": 1}
    # candidate 4 meets (16) but not every Theorem-1 hypothesis: not a counterexample
    assert a["counterexample_indices"] == [0]
    assert a["candidates"] == 5 and a["runs"] == 10
    assert contingency(cands, {"all": lambda c: True})["all"] == {
        "converged": 2, "bounded": 1, "diverged": 2}


# ---------------------------------------------------------------------------
# search
# ---------------------------------------------------------------------------


def _tiny():
    return make_small_design(steps=30)


def _tiny_space(**kw):
    table = {"k1": [0.05, 0.6], "k2[1]": [0.0, 0.6], "switching": ["sign", "sat"],
             "samples": 2, "x0_spread": 0.05} | kw
    return space_from_table(table, m=2)


def test_chunked_vm_rollout_is_bitwise_the_simulation():
    from tuning._execution import VM_CHUNK, vm_rollout

    d = make_small_design(steps=VM_CHUNK + 37)
    a = fsmc_sym.simulate(d)
    b = fsmc_sym.simulate(d, rollout=vm_rollout(d))
    assert not a.diverged and a.n_steps == b.n_steps == VM_CHUNK + 37
    assert np.array_equal(a.states, b.states) and np.array_equal(a.u, b.u)


def test_search_over_sign_and_sat_with_a_boundary_layer_range():
    d = _tiny()
    sp = _tiny_space(boundary_layer=[0.05, 0.5])
    run = search(d, sp, budget=8, seed=0, progress=False)
    assert len(run.candidates) == 8
    assert {c.switching for c in run.candidates} == {"sign", "sat"}
    assert all("boundary_layer[2]" in c.params for c in run.candidates)


def test_population_and_decode():
    assert population_size(200, 12) == (40, 5)
    assert population_size(3, 12) == (3, 1)
    sp = _tiny_space()
    sw, p = decode(sp, [0.123456789, 0.2, 0.3, 1.7])
    assert sw == "sat" and p == {"k1[1]": 0.123457, "k2[1]": 0.2, "k1[2]": 0.3}
    assert decode(sp, [0.1, 0.1, 0.1, 0.2])[0] == "sign"


def test_search_is_reproducible_with_a_seed():
    d, sp = _tiny(), _tiny_space()
    a = search(d, sp, budget=10, seed=3, progress=False)
    b = search(d, sp, budget=10, seed=3, progress=False)
    c = search(d, sp, budget=10, seed=4, progress=False)
    assert len(a.candidates) == 10
    assert [x.key for x in a.candidates] == [x.key for x in b.candidates]
    assert [x.objective for x in a.candidates] == [x.objective for x in b.candidates]
    assert [x.key for x in a.candidates] != [x.key for x in c.candidates]
    # the hypothesis verdicts follow the parameters: (16) needs k2 > alpha/(2 beta) + beta/2
    # = 0.1 (alpha = 0.01, beta = 0.1, G = 1; subsystem 2 keeps k2 = 0.2)
    verdicts = {x.hypotheses["verdicts"]["gain_16"] for x in a.candidates}
    assert verdicts == {"PASS", "FAIL"}
    for x in a.candidates:
        assert x.hypotheses["verdicts"]["gain_16"] == ("PASS" if x.params["k2[1]"] > 0.1
                                                       else "FAIL")


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------


def _design_file(tmp_path, tune=None):
    raw = make_small_design_dict(steps=30)
    if tune is not None:
        raw["tune"] = tune
    p = tmp_path / "small.toml"
    p.write_text(to_toml(raw))
    return p


@pytest.mark.parametrize("extra, needle", [
    (["--budget", "0"], "--budget must be an integer >= 1, got 0"),
    (["--budget", "-5"], "--budget must be an integer >= 1, got -5"),
    (["--seed", "-1"], "--seed must be an integer >= 0"),
    (["--workers", "0"], "--workers must be an integer >= 1"),
])
def test_tune_bad_arguments_exit_2(tmp_path, capsys, extra, needle):
    p = _design_file(tmp_path)
    assert main(["tune", str(p), "--out", str(tmp_path / "o"), *extra]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_tune_bad_space_file_exit_2(tmp_path, capsys):
    p = _design_file(tmp_path)
    sp = tmp_path / "space.toml"
    sp.write_text("[tune]\nk1 = [0.5, 0.1]\n")
    assert main(["tune", str(p), "--out", str(tmp_path / "o"), "--space", str(sp)]) == 2
    assert "space.toml:tune.k1 must be a range [lo, hi] with lo < hi" in capsys.readouterr().err
    sp.write_text("[tune]\nk7 = [0.1, 0.5]\n")
    assert main(["tune", str(p), "--out", str(tmp_path / "o"), "--space", str(sp)]) == 2
    assert "k7 is not a tunable parameter" in capsys.readouterr().err
    assert main(["tune", str(p), "--out", str(tmp_path / "o"),
                 "--space", str(tmp_path / "missing.toml")]) == 2
    assert "space file: cannot read design file" in capsys.readouterr().err


@pytest.mark.slow
def test_tune_unreachable_scheduler_exit_2(tmp_path, capsys):
    import time

    p = _design_file(tmp_path, tune={"k1": [0.05, 0.6], "samples": 2})
    t0 = time.perf_counter()
    rc = main(["tune", str(p), "--out", str(tmp_path / "o"), "--budget", "2",
               "--scheduler", "tcp://127.0.0.1:9"])
    assert rc == 2 and time.perf_counter() - t0 < 30
    err = capsys.readouterr().err
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "candidates.jsonl").exists()


@pytest.mark.slow
def test_tune_end_to_end_tiny_budget_and_resume(tmp_path, capsys):
    p = _design_file(tmp_path, tune={"k1": [0.05, 0.6], "k2": [0.05, 0.6],
                                     "switching": ["sat"], "samples": 2, "x0_spread": 0.05})
    out = tmp_path / "o"
    rc = main(["tune", str(p), "--out", str(out), "--budget", "6", "--seed", "1"])
    assert rc in (0, 1)
    text = capsys.readouterr().out
    assert "6 candidates, 12 runs" in text
    for f in ("best.toml", "best.verification.json", "claim_audit.json", "claim_audit.png",
              "claim_audit.svg", "tune.json", "candidates.jsonl"):
        assert (out / f).is_file(), f
    best = fsmc_sym.load_design(out / "best.toml")
    summary = json.loads((out / "tune.json").read_text())
    bparams = summary["best"]["params"]
    assert best.subsystems[0].k1 == bparams["k1[1]"]
    assert best.subsystems[1].k2 == bparams["k2[2]"]
    assert all(s.switching == "sat" for s in best.subsystems)
    # fsmc verify accepts the written design (exit 0 or 1, never 2)
    assert main(["verify", str(out / "best.toml")]) in (0, 1)
    audit = json.loads((out / "claim_audit.json").read_text())
    tot = sum(sum(r.values()) for r in audit["gain16_x_outcome"].values())
    assert tot == audit["candidates"] == 6
    assert rc == (0 if summary["status"] == "tuned" else 1)
    # a second run into the same folder needs --resume; with it nothing is re-evaluated
    capsys.readouterr()
    assert main(["tune", str(p), "--out", str(out), "--budget", "6", "--seed", "1"]) == 2
    assert "already holds a tune" in capsys.readouterr().err
    lines = (out / "candidates.jsonl").read_text().splitlines()
    assert main(["tune", str(p), "--out", str(out), "--budget", "6", "--seed", "1",
                 "--resume"]) == rc
    assert (out / "candidates.jsonl").read_text().splitlines() == lines
    again = json.loads((out / "tune.json").read_text())
    assert again["best"]["key"] == summary["best"]["key"]
    # another seed is another tune: refused on resume
    assert main(["tune", str(p), "--out", str(out), "--budget", "6", "--seed", "2",
                 "--resume"]) == 2
    assert "another seed" in capsys.readouterr().err


# ---------------------------------------------------------------------------
# the committed results of reports/claim_audit.sh
# ---------------------------------------------------------------------------

_EXAMPLES = sorted(__import__("conftest").EXAMPLES_DIR.glob("*.toml"))
_TUNED = [p for p in _EXAMPLES if p.name.startswith("tuned_")]
_CEX = [p for p in _EXAMPLES if p.name.startswith("counterexample_theorem1")]


def _files_or_skip(files, what):
    if files:
        return files
    return [pytest.param(None, marks=pytest.mark.skip(
        reason=f"no {what} committed (reports/claim_audit.sh found none)"))]


@pytest.mark.slow
@pytest.mark.parametrize("path", _files_or_skip(_TUNED, "examples/tuned_*.toml"),
                         ids=lambda p: getattr(p, "stem", "none"))
def test_committed_tuned_design_converges_with_16_met(path):
    from verification import verify

    res = verify(fsmc_sym.load_design(path))
    for name in ("gain_16", "closed_loop_simulation"):
        assert res.by_name(name) and all(c.passed for c in res.by_name(name)), name


@pytest.mark.slow
@pytest.mark.parametrize("path", _files_or_skip(_CEX, "examples/counterexample_theorem1*.toml"),
                         ids=lambda p: getattr(p, "stem", "none"))
def test_committed_counterexample_meets_the_hypotheses_and_diverges(path):
    from tuning import THEOREM1_HYPOTHESES
    from verification import verify

    res = verify(fsmc_sym.load_design(path))
    for name in THEOREM1_HYPOTHESES:
        assert res.by_name(name) and all(c.passed for c in res.by_name(name)), name
    (cl,) = res.by_name("closed_loop_simulation")
    assert cl.evidence["diverged"] is True
