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
from conftest import EXAMPLES_DIR, make_small_design, make_small_design_dict, to_toml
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
    tune_design,
)
from tuning.audit import counterexample_suspects, plot_outcome_maps
from tuning.objective import rank_key
from tuning.search import Candidate, decode, initial_states, population_size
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
    ({"steps": 0}, "tune.steps must be an integer in 1..1000000, got 0"),
    ({"steps": 2.5}, "tune.steps must be an integer in 1..1000000, got 2.5"),
    ({"tol": 0.0}, "tune.tol must be a finite number > 0, got 0.0"),
    ({"tol": "small"}, "tune.tol must be a finite number > 0, got 'small'"),
    ({"x0_lower": [0.0, 0.0]}, "tune.x0_lower needs tune.x0_upper too"),
    ({"x0_lower": [0.0, 0.0], "x0_upper": [1.0]},
     "tune.x0_upper must have 2 entries (one per state), got 1"),
    ({"x0_lower": [0.0, 2.0], "x0_upper": [1.0, 1.0]},
     "tune.x0_lower[1] must be <= x0_upper[1], got 2 > 1"),
    ({"x0_lower": [0.0, "a"], "x0_upper": [1.0, 1.0]}, "tune.x0_lower[1] must be a finite"),
    ({"x0_lower": [0.0, 0.0], "x0_upper": [1.0, 1.0], "x0_spread": 0.1},
     "give either x0_spread or the box x0_lower / x0_upper, got both"),
    ({"plant_options": "cube"}, "tune.plant_options must be a table, got str 'cube'"),
    ({"log_scale": ["k9"]}, "tune.log_scale[0] must be one of k1, k2"),
    ({"finalists": -1}, "tune.finalists must be an integer >= 0, got -1"),
    ({"k2": [0.0, 1.0], "log_scale": ["k2"]},
     "tune.log_scale: k2[1] needs a range with lo > 0"),
])
def test_space_rejects_bad_tables_naming_the_field(table, needle):
    with pytest.raises(DesignError) as exc:
        space_from_table(table, m=2, n=2)
    assert needle in str(exc.value)


def test_space_settings_are_optional_and_read():
    dflt = default_space(make_small_design())
    sp = space_from_table({"steps": 400, "tol": 0.001, "x0_lower": [-0.1, 0.0],
                           "x0_upper": [0.1, 0.2], "plant_options": {"coupling": 0.0}},
                          m=2, n=2, defaults={"ranges": dflt.ranges,
                                              "switching": dflt.switching})
    assert sp.ranges == dflt.ranges and sp.switching == ("sign", "sat")
    assert (sp.steps, sp.tol, sp.x0_lower, sp.x0_upper) == (400, 0.001, (-0.1, 0.0),
                                                            (0.1, 0.2))
    assert sp.plant_options == (("coupling", 0.0),)
    assert sp.horizon(50) == 400 and dflt.horizon(50) == 200
    lg = space_from_table({"G_scale": [0.1, 100.0], "log_scale": ["G_scale"]}, m=1)
    (r,) = lg.ranges
    assert r.log and r.search_bounds() == (-1.0, 2.0) and r.value(1.0) == 10.0
    assert lg.to_dict()["log_scale"] == ["G_scale[1]"]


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
    assert sp.dim == 14
    # issue 17: sign and sat, a boundary-layer range, G up to 100, a horizon 4x the design's
    assert sp.switching == ("sign", "sat")
    by = {r.key: r for r in sp.ranges}
    assert (by["boundary_layer[1]"].lo, by["boundary_layer[1]"].hi) == (0.01, 1.0)
    assert by["G_scale[2]"].hi == 100.0 and by["G_scale[2]"].log
    assert sp.horizon(d.steps) == 4 * d.steps


def test_design_file_tune_box_is_checked_against_the_state_dimension(tmp_path):
    raw = make_small_design_dict()
    raw["tune"] = {"x0_lower": [0.0, 0.0, 0.0], "x0_upper": [1.0, 1.0, 1.0]}
    p = tmp_path / "d.toml"
    p.write_text(to_toml(raw))
    with pytest.raises(DesignError, match=r"tune\.x0_lower must have 2 entries"):
        fsmc_sym.load_design(p)


def test_a_space_file_of_settings_only_searches_the_default_ranges(tmp_path):
    from tuning import resolve_space

    d = make_small_design()
    p = tmp_path / "space.toml"
    p.write_text('[tune]\nplant_options = { coupling = 0.0 }\nsteps = 99\n')
    sp = resolve_space(d, p)
    assert sp.ranges == default_space(d).ranges and sp.switching == ("sign", "sat")
    assert sp.plant_options == (("coupling", 0.0),) and sp.horizon(d.steps) == 99
    p.write_text('[tune]\nx0_lower = [0.0]\nx0_upper = [1.0]\n')
    with pytest.raises(DesignError, match=r"space\.toml:tune\.x0_lower must have 2 entries"):
        resolve_space(d, p)


def test_initial_states_in_the_box_start_at_x0():
    d = make_small_design()
    sp = space_from_table({"samples": 50, "x0_lower": [0.3, -0.2], "x0_upper": [0.5, -0.1]},
                          m=2, n=2, defaults={"ranges": default_space(d).ranges})
    X = initial_states(d, sp, seed=1)
    assert X.shape == (50, 2) and np.array_equal(X[0], d.simulation.x0)
    assert np.all(X[1:] >= [0.3, -0.2]) and np.all(X[1:] <= [0.5, -0.1])
    assert X[1:, 0].max() - X[1:, 0].min() > 0.15  # spread over the box, not a point


def test_tune_design_applies_horizon_tol_and_plant_options():
    d = make_small_design(steps=30)
    sp = space_from_table({"tol": 0.002, "plant_options": {"coupling": 0.0}}, m=2, n=2,
                          defaults={"ranges": default_space(d).ranges})
    t = tune_design(d, sp)
    assert t.steps == 120 and t.verification.convergence_tol == 0.002
    assert dict(t.plant_spec.options)["coupling"] == 0.0 and t.hash() != d.hash()
    assert dict(d.plant_spec.options)["coupling"] == 0.2  # the original is untouched
    bad = space_from_table({"plant_options": {"nonsense": 1}}, m=2)
    with pytest.raises(DesignError, match=r"tune\.plant_options"):
        tune_design(d, bad)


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


def _mets(outcomes, ise=0.1, chat=0.0, mu=1.0, div_step=20):
    k = len(outcomes)
    return {"outcome": np.array(outcomes), "ise": np.full(k, ise),
            "chattering": np.full(k, chat), "max_u": np.full(k, mu),
            "diverged_step": np.where(np.array(outcomes) == "diverged", div_step, -1)}


def _sc(outcomes, settle=None, steps=100, **kw):
    mets = _mets(outcomes, **{k: kw.pop(k) for k in ("ise", "chat", "mu", "div_step")
                              if k in kw})
    st = np.full(len(outcomes), 50.0) if settle is None else np.asarray(settle, dtype=float)
    return score(mets, st, steps, **kw)


def _order(*scores):
    keys = [rank_key(s.to_dict()) for s in scores]
    vals = [s.value for s in scores]
    return keys == sorted(keys) and vals == sorted(vals) and len(set(keys)) == len(keys)


def test_rank_is_the_closed_loop_first_hypotheses_last():
    conv = ["converged"] * 4
    # issue 17: converging and failing every hypothesis beats diverging and meeting them all
    assert _order(_sc(conv, hypotheses_failed=9), _sc(["diverged"] * 4, hypotheses_failed=0))
    # the fraction converged first, even against a huge ISE
    assert _order(_sc(conv, ise=1e9), _sc(["converged"] * 3 + ["small"], ise=0.0))
    # the four classes of fsmc campaign, best first: small beats large beats diverged
    assert _order(_sc(["small", "converged"]), _sc(["large", "converged"]),
                  _sc(["diverged", "converged"]))
    assert _order(_sc(["small"] * 3 + ["large"], ise=1e9), _sc(["small", "large", "large",
                                                                 "large"], ise=0.0))
    # among diverging designs the one that stays finite longer, whatever the hypotheses
    late, early = _sc(["diverged"] * 4, div_step=80, hypotheses_failed=5), _sc(
        ["diverged"] * 4, div_step=10, hypotheses_failed=0)
    assert _order(late, early) and late.survival == pytest.approx(0.8)
    # but never against the fraction diverged, nor the fraction large
    assert _order(_sc(["diverged", "large"], div_step=1),
                  _sc(["diverged", "diverged"], div_step=100))
    assert _order(_sc(["diverged", "small"], div_step=1),
                  _sc(["diverged", "large"], div_step=100))
    # then ISE, then the settling horizon, then chattering, then max |u|
    assert _order(_sc(conv, ise=0.1), _sc(conv, ise=0.2))
    assert _order(_sc(conv, settle=[10, 10, 10, 10]), _sc(conv, settle=[10, 10, 10, 60]))
    assert _order(_sc(conv, chat=0.1), _sc(conv, chat=0.5))
    assert _order(_sc(conv, mu=1.0), _sc(conv, mu=2.0))
    # the hypotheses only break an exact tie
    a, b = _sc(conv, hypotheses_failed=0), _sc(conv, hypotheses_failed=3)
    assert rank_key(a.to_dict()) < rank_key(b.to_dict()) and a.value == b.value
    assert rank_key(_sc(conv, ise=0.1, hypotheses_failed=5).to_dict()) < rank_key(
        _sc(conv, ise=0.2, hypotheses_failed=0).to_dict())
    # a settling horizon counts only for a converged run
    s = _sc(["small", "converged"], settle=[10, 20], steps=100)
    assert s.settling == pytest.approx((1.0 + 0.2) / 2)
    s = _sc(["converged", "small", "large", "large", "diverged"], hypotheses_failed=2)
    assert (s.converged, s.small, s.large, s.diverged, s.hypotheses_failed) == (1, 1, 2, 1, 2)
    with pytest.raises(ValueError, match="unknown outcome"):
        _sc(["exploded"])
    with pytest.raises(ValueError, match="unknown outcome 'bounded'"):  # the old label
        _sc(["bounded"])


def test_scalar_objective_is_exact_on_the_outcome_levels_up_to_max_runs():
    """One run more converged, diverged or large moves the scalar past every lower level."""
    from tuning.objective import MAX_RUNS

    R = MAX_RUNS
    worst_low = dict(ise=1e9, chat=1e9, mu=1e9)
    pairs = [(["converged"] * R, ["converged"] * (R - 1) + ["small"]),
             (["small"] * R, ["small"] * (R - 1) + ["large"]),
             (["large"] * R, ["large"] * (R - 1) + ["diverged"])]
    for better, worse in pairs:
        a = _sc(better, steps=100, div_step=0, **worst_low)
        b = _sc(worse, steps=100, div_step=100)
        assert rank_key(a.to_dict()) < rank_key(b.to_dict()) and a.value < b.value


def test_certified_ranks_above_uncertified_only_among_equal_outcomes():
    conv, part = ["converged"] * 4, ["converged"] * 3 + ["small"]
    cert = _sc(conv, ise=0.5, certified=True).to_dict()
    assert rank_key(cert) < rank_key(_sc(conv, ise=0.1).to_dict())
    assert rank_key(_sc(conv, ise=0.9).to_dict()) < rank_key(
        _sc(part, ise=0.0, certified=True).to_dict())
    # the certificate does not lift a design over one with fewer large runs either
    assert rank_key(_sc(["small", "converged"], ise=0.9).to_dict()) < rank_key(
        _sc(["large", "converged"], ise=0.0, certified=True).to_dict())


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
        _cand(1, True, True, True, "converged", ["converged", "small"]),
        _cand(2, False, False, True, "converged", ["converged", "converged"]),
        _cand(3, False, False, False, "large", ["small", "diverged"]),
        _cand(4, True, False, True, "diverged", ["diverged", "converged"]),
        _cand(5, False, False, True, "small", ["small", "large"]),
    ]
    a = claim_audit(cands)
    # the four classes of fsmc campaign, in their order, in every table
    assert a["gain16_x_outcome"] == {
        "(16) holds": {"converged": 1, "small": 0, "large": 0, "diverged": 2},
        "(16) fails": {"converged": 1, "small": 1, "large": 1, "diverged": 0}}
    assert all(list(r) == ["converged", "small", "large", "diverged"]
               for r in a["gain16_x_outcome"].values())
    assert a["gain16_x_outcome_all_runs"] == {
        "(16) holds": {"converged": 2, "small": 1, "large": 0, "diverged": 3},
        "(16) fails": {"converged": 2, "small": 2, "large": 1, "diverged": 1}}
    assert a["theorem1_x_outcome"]["every Theorem-1 hypothesis holds"] == {
        "converged": 1, "small": 0, "large": 0, "diverged": 1}
    assert a["gain16_reaching_x_outcome"]["(16) holds, reaching fails"] == {
        "converged": 0, "small": 0, "large": 0, "diverged": 1}
    # candidate 4 meets (16) but not every Theorem-1 hypothesis: not a counterexample
    assert a["counterexample_indices"] == [0]
    assert a["candidates"] == 6 and a["runs"] == 12
    assert contingency(cands, {"all": lambda c: True})["all"] == {
        "converged": 2, "small": 1, "large": 1, "diverged": 2}
    assert cands[5].counts == {"converged": 0, "small": 1, "large": 1, "diverged": 0}


def test_audit_separates_unchecked_hypotheses_and_suspects():
    cands = [_cand(0, True, None, False, "diverged", ["diverged"]),
             _cand(1, True, False, True, "diverged", ["diverged"]),
             _cand(2, False, None, True, "diverged", ["diverged"]),
             _cand(3, True, None, True, "converged", ["converged"])]
    a = claim_audit(cands)
    zero = {"converged": 0, "small": 0, "large": 0}
    assert a["theorem1_x_outcome"] == {
        "every Theorem-1 hypothesis holds": {**zero, "diverged": 0},
        "some Theorem-1 hypothesis fails": {**zero, "diverged": 1},
        "not every Theorem-1 hypothesis checked": {**zero, "converged": 1, "diverged": 2}}
    # a suspect meets (16), has no known failing hypothesis and diverges: only candidate 0
    assert [c.index for c in counterexample_suspects(cands)] == [0]
    assert a["counterexample_suspects"] == 1 and a["counterexamples_found"] == 0


def test_outcome_maps_draw_the_four_classes_in_campaign_colours():
    from matplotlib.colors import to_hex

    d = make_small_design(steps=30)
    space = space_from_table({"k1": [0.05, 0.6], "k2": [0.0, 0.6]}, m=2)
    cands = [Candidate(j, str(j), "sign", {"k1[1]": 0.1 * j, "k2[1]": 0.05 * j,
                                           "k1[2]": 0.1, "k2[2]": 0.1},
                       {"gain_16": True}, {"outcome": o}, [o], {}, 0.0)
             for j, o in enumerate(("converged", "small", "large", "diverged"))]
    fig = plot_outcome_maps(cands, space, d.m)
    labels = fig.legends[0].get_texts()
    assert [t.get_text() for t in labels] == [f"{o}, (16) holds" for o in
                                              ("converged", "small", "large", "diverged")]
    colours = {to_hex(h.get_facecolor()[0]) for h in fig.legends[0].legend_handles}
    assert colours == {"#2ca02c", "#1f77b4", "#ff7f0e", "#d62728"}
    assert fig.get_layout_engine() is None      # no constrained layout (issue 21)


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
    # sat candidates carry the boundary layer; sign ones have none (sgn does not use it)
    assert all(("boundary_layer[2]" in c.params) == (c.switching == "sat")
               for c in run.candidates)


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


def test_ladder_settling_horizon_is_where_the_run_stays_converged():
    from fsmc_sym.campaign.runner import evaluate_runs as campaign_runs
    from tuning._execution import evaluate_ladder, ladder

    assert ladder(200) == [25, 50, 75, 100, 125, 150, 175, 200]
    assert ladder(3) == [1, 2, 3]
    d = make_small_design(steps=400, references=[{"kind": "constant", "value": 0.0}] * 2)
    rng = np.random.default_rng(0)
    runs = {"x0[0]": rng.uniform(-0.3, 0.3, 6), "x0[1]": rng.uniform(-0.3, 0.3, 6),
            "k1": np.array([0.2, 0.4, 0.6, 0.2, 0.4, 0.6])}
    full, settle = evaluate_ladder(d, runs)
    conv = full["outcome"] == "converged"
    assert conv.any()
    assert np.all(np.isinf(settle[~conv])) and np.all(np.isfinite(settle[conv]))
    hs = ladder(d.steps)
    for j in np.flatnonzero(conv):
        one = {k: v[j:j + 1] for k, v in runs.items()}
        h = int(settle[j])
        assert h in hs
        for hh in hs[hs.index(h):]:  # converged at its settling horizon and every longer one
            assert campaign_runs(d, one, steps=hh).outcome[0] == "converged"
        if h != hs[0]:  # and not at the rung before
            assert campaign_runs(d, one, steps=hs[hs.index(h) - 1]).outcome[0] != "converged"


def test_a_certified_finalist_ranks_first_among_equal_outcomes():
    from tuning.finalists import CERTIFICATE, VerifyCache, judge_finalists
    from tuning.search import TuneRun
    from verification.result import CheckResult, Verdict, VerificationResult

    d = make_small_design(steps=30)
    base = score(_mets(["converged"] * 2, ise=0.1), np.array([10.0, 10.0]), 30).to_dict()
    worse = {**base, "ise": 0.2}
    run = TuneRun()
    for i, sc in enumerate((base, worse)):
        c = Candidate(i, f"c{i}", "sat", {"k1[1]": 0.1 + 0.1 * i}, {}, {"outcome": "converged"},
                      ["converged"] * 2, sc, 0.0)
        run.candidates.append(c)
        run.by_key[c.key] = c

    class FakeCache(VerifyCache):
        def verify(self, design):  # candidate 1 (k1 = 0.2) is certified, candidate 0 is not
            ok = design.subsystems[0].k1 == 0.2
            return VerificationResult(design.name, design.hash(), [CheckResult(
                CERTIFICATE, "certificate", Verdict.PASS if ok else Verdict.FAIL)])

    assert run.best().index == 0
    finals = judge_finalists(d, run, FakeCache(), count=2)
    assert [c.index for c in finals] == [0, 1]
    assert run.best().index == 1 and run.best().verified["certificate"] is True
    assert run.candidates[0].verified["certificate"] is False
    # a candidate with a worse campaign outcome is no finalist: no certificate can lift it
    low = Candidate(2, "c2", "sat", {"k1[1]": 0.2}, {}, {"outcome": "small"},
                    ["converged", "small"], {**base, "converged": 1, "small": 1}, 0.0)
    run.candidates.append(low)
    run.by_key[low.key] = low
    # the best (1) is certified now: no later finalist can outrank it, none is verified
    assert [c.index for c in judge_finalists(d, run, FakeCache(), count=5)] == [1]
    assert low.verified is None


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


def _known_space(tmp_path, **kw):
    """A --space file around issue 17's converging design of the cube reading: sat, boundary
    layer 0.1, k1 = 0.1, k2 = 0.5, alpha = 0.01, beta = 0.9, G = 10 I (converges >= 100 steps)."""
    table = {"plant_options": {"root": "cube"}, "switching": "sat", "samples": 4,
             "boundary_layer": [0.099, 0.101], "k1": [0.099, 0.101], "k2": [0.499, 0.501],
             "alpha": [0.0099, 0.0101], "beta": [0.899, 0.901], "G_scale": [9.99, 10.01]} | kw
    p = tmp_path / "space.toml"
    p.write_text(to_toml({"tune": table}))
    return p


@pytest.mark.slow
def test_tune_cube_reading_exits_0_on_a_converging_design(tmp_path, capsys, monkeypatch):
    from conftest import EXAMPLES_DIR

    monkeypatch.setattr("tuning.command._save_maps", lambda *a: None)  # figures: tested above
    out = tmp_path / "o"
    rc = main(["tune", str(EXAMPLES_DIR / "paper_numerical.toml"), "--out", str(out),
               "--budget", "2", "--space", str(_known_space(tmp_path))])
    text = capsys.readouterr().out
    summary = json.loads((out / "tune.json").read_text())
    assert rc == 0 and summary["status"] == "tuned", text
    assert "2 candidates, 8 runs of 200 steps" in text
    assert summary["best"]["outcomes"] == ["converged"] * 4
    best = fsmc_sym.load_design(out / "best.toml")
    # best.toml carries the tune's horizon and reading, so fsmc verify judges what was ranked
    assert best.steps == 200 and dict(best.plant_spec.options)["root"] == "cube"
    assert summary["best_verification"]["closed_loop_converged"] is True
    assert summary["verified"] >= 1 and summary["best"]["verified"]["role"] == "finalist"
    # --require-certificate: exit 0 only with a passing closed_loop_certificate check
    cert = summary["best"]["verified"]["certificate"]
    rc = main(["tune", str(EXAMPLES_DIR / "paper_numerical.toml"), "--out", str(out),
               "--budget", "2", "--space", str(_known_space(tmp_path)), "--resume",
               "--require-certificate"])
    again = json.loads((out / "tune.json").read_text())
    assert rc == (0 if cert is True else 1)
    assert again["status"] == ("tuned" if cert is True else "uncertified")


def test_tune_exit_1_says_why_when_the_best_does_not_converge_everywhere(tmp_path, capsys,
                                                                         monkeypatch):
    from conftest import EXAMPLES_DIR

    monkeypatch.setattr("tuning.command._save_maps", lambda *a: None)
    out = tmp_path / "o"
    # the same design judged over the paper's 50 steps: it has not converged yet
    rc = main(["tune", str(EXAMPLES_DIR / "paper_numerical.toml"), "--out", str(out),
               "--budget", "1", "--space", str(_known_space(tmp_path, steps=50,
                                                                    finalists=0))])
    text = capsys.readouterr().out
    summary = json.loads((out / "tune.json").read_text())
    assert rc == 1 and summary["status"] == "none_converged"
    # no finalists: the best alone is verified (for best.verification.json)
    assert summary["finalists"] == [] and summary["best"]["verified"]["role"] == "best"
    # the four classes of fsmc campaign (tail max |e|, |S| < small_tol = 1: small)
    assert ("converges in 0 of 4 campaign runs over 50 steps (small 4, large 0, diverged 0)"
            in text), text
    assert summary["best"]["outcomes"] == ["small"] * 4
    assert summary["outcome_classes"] == ["converged", "small", "large", "diverged"]
    assert summary["small_tol"] == 1.0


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
def test_committed_tuned_design_converges(path):
    from verification import verify

    # issue 17: a tuned design is one whose closed loop converges; (16) is audited, not required
    res = verify(fsmc_sym.load_design(path))
    cl = res.by_name("closed_loop_simulation")
    assert cl and all(c.passed for c in cl)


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


def test_no_theorem1_counterexample_is_written_for_a_variant_law():
    """Theorem 1 is about law (15): a tune of a gao-law design labels no counterexample."""
    from tuning.command import _paper_law

    assert _paper_law(fsmc_sym.load_design(EXAMPLES_DIR / "paper_numerical.toml"))
    gao = fsmc_sym.load_design(EXAMPLES_DIR / "tuned_paper_numerical_cube_gao.toml")
    assert not _paper_law(gao)
