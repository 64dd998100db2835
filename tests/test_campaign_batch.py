"""Campaign batch rollouts: <prefix>_run_batch against separate rollouts, sampling, spec.

The reference metrics below are an independent numpy implementation of the
definitions in fsmc_sym.campaign.runner / fsmc_sym.model.outcome, written to sum in the
same order as the C (so that equality can be bitwise).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import EXAMPLES_DIR, make_small_design, make_small_design_dict

import fsmc_sym as fs
from fsmc_sym.base.errors import DesignError
from fsmc_sym.campaign.runner import BatchResult, evaluate_runs, run_batch, sample_runs
from fsmc_sym.design import params as _params
from fsmc_sym.design.campaign_spec import CampaignSpec
from fsmc_sym.model.controller import adaptive_layout
from fsmc_sym.model.loop import _first_bad, closed_loop_rollout, initial_state
from fsmc_sym.model.outcome import chattering_window, tail_steps
from fsmc_sym.model.parametric import parametric_step

N = 200


@pytest.fixture(scope="module")
def chain4():
    return fs.load_design(EXAMPLES_DIR / "campaign_chain_n4.toml")


def _seqsum(v: np.ndarray) -> float:
    return float(np.cumsum(v)[-1]) if v.size else 0.0


def _theta_norm4(t: np.ndarray) -> float:
    sq = t * t
    main = (t.size // 4) * 4
    r = [_seqsum(sq[j:main:4]) for j in range(4)]
    for v in sq[main:]:
        r[0] = r[0] + v
    return math.sqrt((r[0] + r[1]) + (r[2] + r[3]))


def ref_metrics(design, w0: np.ndarray, W: np.ndarray, R: np.ndarray) -> dict:
    """Metrics of one trajectory (W, REC over N steps) by the documented definitions."""
    n_steps = R.shape[1]
    m, tol = design.m, design.verification.convergence_tol
    bad, _ = _first_bad(W, R, design.simulation.divergence_threshold)
    keep = n_steps if bad is None else min(bad, n_steps)
    e, S, u = (R[j * m:(j + 1) * m, :keep] for j in (2, 3, 4))
    states = np.hstack([w0[:, None], W[:, :keep]])[:, :keep]
    z0 = 2 * design.n
    th = [max(_theta_norm4(states[z0 + off + 1:z0 + off + 1 + M, k])
              for off, M in adaptive_layout(design)) for k in range(keep)]
    out = {"diverged_step": -1 if bad is None else bad, "steps_kept": keep,
           "final_e": np.max(np.abs(e[:, -1])) if keep else np.nan,
           "final_S": np.max(np.abs(S[:, -1])) if keep else np.nan,
           "max_u": np.max(np.abs(u)) if keep else np.nan,
           "ise": _seqsum((e.T * e.T).ravel()) * design.Ts,
           "max_theta": max(th) if keep else np.nan}
    if bad is not None:
        out.update(outcome="diverged", chattering=np.nan, chatters=False, tail_max=np.nan)
        return out
    tail = tail_steps(n_steps)
    worst = max(np.max(np.abs(e[:, -tail:])), np.max(np.abs(S[:, -tail:])))
    small = design.verification.small_tol
    out["tail_max"] = worst
    out["outcome"] = ("converged" if tol - worst > 0 else "small" if small - worst > 0
                      else "large")
    half = chattering_window(n_steps)
    rates, chat = [], False
    for i in range(m):
        du = np.diff(u[i, n_steps - half:])
        changes = int(np.count_nonzero(du[:-1] * du[1:] < 0))
        rate = changes / (du.size - 1) if du.size > 1 else 0.0
        amp = _seqsum(np.abs(du)) / du.size if du.size else 0.0
        rates.append(rate)
        chat = chat or (rate > 0.5 and amp > tol)
    out.update(chattering=max(rates), chatters=chat)
    return out


def _assert_equal_metrics(batch: BatchResult, refs: list[dict], what: str) -> None:
    for key in refs[0]:
        got = getattr(batch, key)
        want = np.array([r[key] for r in refs])
        if got.dtype.kind in "fc":
            same = np.array_equal(got.astype(float), want.astype(float), equal_nan=True)
        else:
            same = np.array_equal(got, want)
        assert same, f"{what}: {key} differs: batch {got} vs separate {want}"


def tables_equal(a, b) -> bool:
    """Same columns, same values (NaN equals NaN)."""
    if a.column_names != b.column_names or a.num_rows != b.num_rows:
        return False
    for c in a.column_names:
        x = a.column(c).to_numpy(zero_copy_only=False)
        y = b.column(c).to_numpy(zero_copy_only=False)
        if x.dtype.kind == "f":
            if not np.array_equal(x, y, equal_nan=True):
                return False
        elif not np.array_equal(x, y):
            return False
    return True


def _runs(design, K: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-2.5, 2.5, (K, design.n))
    params = {"k1": rng.uniform(0.0, 2.4, K), "k2[2]": rng.uniform(0.05, 0.2, K),
              "eps_h": rng.uniform(0.0, 0.05, K), "boundary_layer": rng.uniform(0.02, 0.2, K),
              "alpha": rng.uniform(0.001, 0.05, K), "plant.coupling": rng.uniform(0, 0.6, K)}
    params["k1"][0] = 2.3          # diverges
    return x0, params


def test_batch_bitwise_equal_to_separate_rollouts(chain4):
    """run_batch == K separate runs of the campaign build (prun) == K separate VM rollouts
    of the design with the values as constants (the default build is bitwise the VM)."""
    K = 10
    x0, params = _runs(chain4, K)
    batch = run_batch(chain4, x0=x0, params=params, steps=N)
    assert len(batch) == K and batch.outcome[0] == "diverged"
    assert "diverged" in set(batch.outcome) and {"small", "large"} & set(batch.outcome)
    names = list(params)
    refs = [_params.parse_param(nm, chain4) for nm in names]
    from fsmc_sym.campaign.runner import _payload
    from fsmc_sym.codegen._cbatch import load_batch_library

    lib = load_batch_library(_payload(chain4, refs))
    sep_c, sep_vm = [], []
    for r in range(K):
        vals = [params[nm][r] for nm in names]
        w0 = initial_state(chain4)
        w0[:chain4.n] = x0[r]
        W, R = lib.prun(w0, vals, N)
        sep_c.append(ref_metrics(chain4, w0, W, R))
        d_r = _params.apply_params(chain4, refs, vals)
        with np.errstate(all="ignore"):
            Wv, Rv = (np.asarray(v) for v in closed_loop_rollout(d_r, N)(w0, 0.0))
        sep_vm.append(ref_metrics(chain4, w0, Wv, Rv))
    _assert_equal_metrics(batch, sep_c, "batch vs separate C runs")
    _assert_equal_metrics(batch, sep_vm, "batch vs separate VM rollouts of constant designs")


def test_batch_beta_and_G_scale_match_constant_designs_to_rounding(chain4):
    """beta and G_scale: the constant design folds constants (SX), so equal to rounding only."""
    K = 4
    rng = np.random.default_rng(3)
    params = {"beta": rng.uniform(0.01, 0.2, K), "G_scale": rng.uniform(0.5, 2.0, K)}
    batch = run_batch(chain4, params=params, steps=N)
    refs = [_params.parse_param(nm, chain4) for nm in params]
    for r in range(K):
        d_r = _params.apply_params(chain4, refs, [params[nm][r] for nm in params])
        res = fs.simulate(d_r, N)
        assert batch.outcome[r] == ("diverged" if res.diverged else batch.outcome[r])
        np.testing.assert_allclose(batch.final_e[r], np.max(np.abs(res.e[-1])), rtol=1e-9)
        np.testing.assert_allclose(batch.max_u[r], np.max(np.abs(res.u)), rtol=1e-9)


def test_batch_defaults_match_simulation_and_verify_outcome():
    """No inputs: one run from the design's x0, equal to fs.simulate; outcome as fsmc verify."""
    from verification.closed_loop import check_closed_loop_simulation

    d = fs.load_design(EXAMPLES_DIR.parent / "bench" / "designs" / "numerical_bounded.toml")
    b = run_batch(d)
    res = fs.simulate(d)
    assert len(b) == 1
    assert b.final_e[0] == np.max(np.abs(res.e[-1])) and b.max_u[0] == np.max(np.abs(res.u))
    verdict = check_closed_loop_simulation(d, res).verdict.value
    assert b.outcome[0] == "converged" and verdict == "PASS"
    assert b.counts() == {"converged": 1, "small": 0, "large": 0, "diverged": 0}
    t = b.to_table()
    assert t.num_rows == 1 and t.column("outcome").to_pylist() == ["converged"]
    assert "x0[3]" in t.column_names


def test_batch_mx_graph_and_sign_switching():
    """MX graphs (vector code) and sign switching: batch == separate prun runs."""
    d = make_small_design(graph="mx", switching="sign", steps=80)
    K = 5
    rng = np.random.default_rng(4)
    x0 = rng.uniform(-1, 1, (K, d.n))
    params = {"k2": rng.uniform(0.1, 0.5, K), "G_scale": rng.uniform(0.5, 2, K)}
    b = run_batch(d, x0=x0, params=params)
    from fsmc_sym.campaign.runner import _payload
    from fsmc_sym.codegen._cbatch import load_batch_library

    refs = [_params.parse_param(nm, d) for nm in params]
    lib = load_batch_library(_payload(d, refs))
    seps = []
    for r in range(K):
        w0 = initial_state(d)
        w0[:d.n] = x0[r]
        W, R = lib.prun(w0, [params[nm][r] for nm in params], d.steps)
        seps.append(ref_metrics(d, w0, W, R))
    _assert_equal_metrics(b, seps, "MX batch vs separate runs")


def test_evaluate_runs_in_process_chunks_equal_run_batch(chain4):
    K = 37
    x0, params = _runs(chain4, K, seed=7)
    runs = {f"x0[{j}]": x0[:, j] for j in range(chain4.n)} | params
    a = run_batch(chain4, x0=x0, params=params, steps=50)
    b = evaluate_runs(chain4, runs, steps=50, chunk_size=8)
    assert tables_equal(a.to_table(), b.to_table())


@pytest.mark.parametrize("sampling", ["uniform", "lhs", "grid"])
def test_sampling_depends_only_on_seed_and_index(chain4, sampling):
    extra = {"grid_points": [3, 4, 2]} if sampling == "grid" else {"samples": 60}
    spec = CampaignSpec.from_table({"sampling": sampling, "x0_lower": [-1, 0, -2, 0],
                                    "x0_upper": [1, 0, 2, 0], "parameters": {"k1": [0.1, 0.5]},
                                    **extra}, chain4)
    total = spec.samples
    assert total == (24 if sampling == "grid" else 60)
    whole = sample_runs(spec, chain4, 0, total)
    parts = [sample_runs(spec, chain4, a, min(a + 7, total)) for a in range(0, total, 7)]
    for k, v in whole.items():
        assert np.array_equal(v, np.concatenate([p[k] for p in parts])), k
    assert np.all(whole["x0[1]"] == 0) and np.all((whole["k1"] >= 0.1) & (whole["k1"] <= 0.5))
    other = sample_runs(spec, chain4, 0, total, seed=spec.seed + 1)
    if sampling == "grid":
        assert np.array_equal(other["k1"], whole["k1"])
        assert len(np.unique(whole["x0[0]"])) == 3 and len(np.unique(whole["k1"])) == 2
    else:
        assert not np.array_equal(other["k1"], whole["k1"])
    if sampling == "lhs":      # one sample per stratum in every dimension
        for k, lo, hi in spec.dimensions(chain4):
            strata = np.floor((whole[k] - lo) / (hi - lo) * total).astype(int)
            assert sorted(strata) == list(range(total)), k


@pytest.mark.parametrize("table, message", [
    ({"parameters": {"k3": [0, 1]}}, "unknown campaign parameter 'k3'"),
    ({"parameters": {"k1": [0.5, 0.1]}}, "inverted range"),
    ({"parameters": {"k1": [0.5, 0.5]}}, "empty range"),
    ({"parameters": {"k1": []}}, "campaign.parameters.k1 must be a range [lo, hi]"),
    ({"parameters": {"beta": [0.5, 1.5]}}, "must be < 1"),
    ({"parameters": {"k2[3]": [0.1, 0.2]}}, "subsystem index must be in 1..2"),
    ({"parameters": {"plant.order": [1, 2]}}, "structural"),
    ({"parameters": {"plant.spring": [1, 2]}}, "has no option 'spring'"),
    ({"samples": 0, "parameters": {"k1": [0, 1]}}, "campaign.samples must be >= 1"),
    ({"x0_lower": [0, 0, 0, 0], "x0_upper": [1, -1, 0, 0]}, "inverted range"),
    ({"x0_lower": [0, 0, 0, 0]}, "must be given together"),
    ({"samples": 10}, "varies nothing"),
    ({"sampling": "sobol", "parameters": {"k1": [0, 1]}}, "campaign.sampling must be one of"),
    ({"sampling": "grid", "grid_points": 3, "samples": 10, "parameters": {"k1": [0, 1]}},
     "product of grid_points (3)"),
    ({"speed": 1, "parameters": {"k1": [0, 1]}}, "unknown key 'speed'"),
    ({"parameters": {"k1": [0, 1]}, "plot_state": ["x0[0]", "x0[1]"]}, "not a varied"),
])
def test_campaign_table_errors_name_the_field(chain4, table, message):
    with pytest.raises(DesignError) as exc:
        CampaignSpec.from_table(table, chain4)
    assert message in str(exc.value)


def test_campaign_table_in_design_file_and_sign_boundary_layer(tmp_path):
    from conftest import to_toml

    raw = make_small_design_dict(switching="sign")
    raw["campaign"] = {"samples": 5, "parameters": {"boundary_layer": [0.1, 0.2]}}
    p = tmp_path / "d.toml"
    p.write_text(to_toml(raw))
    with pytest.raises(DesignError, match="switching = 'sign'"):
        fs.load_design(p)
    raw["campaign"] = {"samples": 5, "parameters": {"k1": [0.1, 0.2]}}
    p.write_text(to_toml(raw))
    d = fs.load_design(p)
    assert d.campaign.samples == 5 and d.campaign.parameters == (("k1", 0.1, 0.2),)


def test_run_batch_bad_inputs(chain4):
    with pytest.raises(DesignError, match="same number of runs"):
        run_batch(chain4, x0=np.zeros((3, 4)), params={"k1": [0.1, 0.2]})
    with pytest.raises(DesignError, match=r"shape \(K, 4\)"):
        run_batch(chain4, x0=np.zeros((3, 5)))
    with pytest.raises(DesignError, match="must be finite"):
        run_batch(chain4, x0=np.full((1, 4), np.nan))
    with pytest.raises(DesignError, match="must be > 0"):
        run_batch(chain4, params={"alpha": [0.0]})
    with pytest.raises(DesignError, match="steps must be an integer >= 1"):
        run_batch(chain4, steps=0)


def test_parametric_step_arm_plant_options_bitwise():
    """plant.p1 / plant.p3 of the arm as step arguments: the same numbers as the constants."""
    from fsmc_sym.model.loop import closed_loop_step

    d = fs.load_design(EXAMPLES_DIR / "paper_arm_step.toml")
    refs = [_params.parse_param(nm, d) for nm in ("plant.p1", "plant.p3", "k1[2]")]
    vals = [3.1, 0.2, 0.5]
    step_p = parametric_step(d, refs)
    step_c = closed_loop_step(_params.apply_params(d, refs, vals))
    w = initial_state(d)
    for k in range(6):
        a, b = step_p(w, k, vals), step_c(w, k)
        assert np.array_equal(np.asarray(a[0]), np.asarray(b[0])), k
        assert np.array_equal(np.asarray(a[1]), np.asarray(b[1])), k
        w = np.asarray(a[0]).ravel()
    assert not np.array_equal(w, initial_state(d))
    with pytest.raises(DesignError, match="structural"):
        _params.parse_param("plant.discretization", d)


def test_counter_based_uniforms_look_uniform_and_independent():
    from fsmc_sym.campaign.runner import uniforms

    idx = np.arange(20000)
    U = uniforms(7, idx, 3)
    assert U.shape == (20000, 3) and np.all((U >= 0) & (U < 1))
    counts = np.histogram(U[:, 0], bins=10, range=(0, 1))[0]
    assert np.all(np.abs(counts - 2000) < 200), counts        # ~4.5 sigma
    assert np.max(np.abs(np.corrcoef(U.T) - np.eye(3))) < 0.03
    assert np.array_equal(uniforms(7, idx[5:9], 3), U[5:9])
    assert not np.array_equal(uniforms(8, idx[:10], 3), U[:10])
