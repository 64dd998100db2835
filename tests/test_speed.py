"""Issue 21 items 2 and 3: the rollout as a C loop over the step, n = 10 inside the limits,
and a start-up that imports only what a command uses.

The bitwise equality of the compiled rollout with the VM rollout on every example and on
random designs is tests/test_codegen.py's; here: the rollout's code and work memory do
not grow with the horizon, NULL inputs and outputs behave as in CasADi's generated
functions, the n = 10 bench design loads, and ``fsmc --help`` / the facade import no
CasADi or numpy.
"""

from __future__ import annotations

import ctypes
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import make_small_design

import fsmc_sym
from fsmc_sym.base import limits
from fsmc_sym.base.errors import DesignError
from fsmc_sym.codegen import generator as cg

REPO = Path(__file__).resolve().parent.parent


def _rollout_text(build: cg.Build) -> str:
    src = build.path("loop_gen").read_text(encoding="utf-8")
    start = src.index(f"/* {build.prefix}_rollout:")
    return src[start:]


def test_rollout_code_and_work_do_not_grow_with_the_horizon(tmp_path):
    """5 and 5000 steps: the same rollout C but for the number N, the same work sizes;
    the plant and step before it unchanged (byte for byte)."""
    short = cg.generate(make_small_design(steps=5), tmp_path / "a", compile=False)
    long = cg.generate(make_small_design(steps=5000), tmp_path / "b", compile=False)
    ra, rb = _rollout_text(short), _rollout_text(long)
    assert re.sub(r"(?<![0-9])5000(?![0-9])", "5", rb) == ra
    fa, fb = short.functions["rollout"], long.functions["rollout"]
    assert (fa.sz_arg, fa.sz_res, fa.sz_iw, fa.sz_w) == (fb.sz_arg, fb.sz_res, fb.sz_iw,
                                                         fb.sz_w)
    st = short.functions["step"]
    nw, nrec = st.inputs[0][1], st.outputs[1][1]
    assert fa.sz_w == st.sz_w + 2 * nw + nrec and fa.sz_arg == st.sz_arg + 2
    assert fb.outputs == (("W", nw, 5000), ("REC", nrec, 5000))
    pa = short.path("loop_gen").read_text(encoding="utf-8")
    pb = long.path("loop_gen").read_text(encoding="utf-8")
    assert pa[:pa.index(ra)] == pb[:pb.index(rb)]      # plant and step: identical text
    assert "_acc" not in pa and "horzsplit" not in pa     # no mapaccum left in the C


def _call_raw(fn: cg.CFunction, w0: np.ndarray | None, k0: float | None, want_w: bool,
              want_rec: bool, N: int) -> tuple[np.ndarray | None, np.ndarray | None, int]:
    """Call the C rollout with NULL pointers where asked (as CasADi's API allows)."""
    nw, nrec = fn.outputs[0][1], fn.outputs[1][1]
    W = np.full(nw * N, np.nan) if want_w else None
    R = np.full(nrec * N, np.nan) if want_rec else None
    kk = None if k0 is None else np.array([k0])
    keep = [w0, kk]
    for i, a in enumerate(keep):
        fn._arg[i] = None if a is None else a.ctypes.data
    for j, o in enumerate((W, R)):
        fn._res[j] = None if o is None else o.ctypes.data
    rc = fn._fn(ctypes.addressof(fn._arg), ctypes.addressof(fn._res), fn._iw.ctypes.data,
                fn._w.ctypes.data, 0)
    return W, R, rc


def test_rollout_null_inputs_and_outputs(tmp_path):
    """NULL W: REC unchanged (the state goes through the work buffers); NULL REC: W
    unchanged; NULL w0 and k0 read as zeros; and the rollout equals <prefix>_run."""
    d = make_small_design(steps=12)
    lib = cg.load_library(cg.generate(d, tmp_path / "b", compile=True))
    w0 = np.ascontiguousarray(fsmc_sym.initial_state(d), dtype=float)
    W, R = lib.rollout(w0, 3.0)
    Wr, Rr = lib.run(w0, 3.0)
    assert np.array_equal(W, Wr) and np.array_equal(R, Rr)
    fn, N = lib.rollout, d.steps
    _, R2, rc = _call_raw(fn, w0, 3.0, False, True, N)
    assert rc == 0 and np.array_equal(R2.reshape(R.shape, order="F"), R)
    W3, _, rc = _call_raw(fn, w0, 3.0, True, False, N)
    assert rc == 0 and np.array_equal(W3.reshape(W.shape, order="F"), W)
    W4, R4, rc = _call_raw(fn, None, None, True, True, N)
    Wz, Rz = lib.rollout(np.zeros_like(w0), 0.0)
    assert rc == 0
    assert np.array_equal(W4.reshape(W.shape, order="F"), Wz, equal_nan=True)
    assert np.array_equal(R4.reshape(R.shape, order="F"), Rz, equal_nan=True)
    assert not np.array_equal(Wz, W)      # the zeros really were read as the input


def test_n10_bench_design_is_inside_the_limits():
    d = fsmc_sym.load_design(REPO / "bench" / "designs" / "chain_n10.toml")
    assert d.n == 10 == limits.MAX_STATES
    total = sum(s.fuzzy.n_rules for s in d.subsystems)
    assert total == 5 * 3 ** 10 <= limits.MAX_TOTAL_RULES
    limits.check_plant(10, 5)
    with pytest.raises(DesignError, match="more than the limit 300000"):
        limits.check_plant(10, 6)
    with pytest.raises(DesignError, match="n must be <= 10"):
        limits.check_plant(11, 1)


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\n"
                          "print(' '.join(sorted(m.split('.')[0] for m in sys.modules)))"],
                         capture_output=True, text=True, check=True, cwd=REPO, timeout=120)
    return set(out.stdout.split())


def test_help_and_facade_import_no_heavy_package():
    """``fsmc --help`` and ``import fsmc_sym`` load neither CasADi nor numpy (nor cvxpy,
    matplotlib, scipy, distributed); the first use of a public name imports its module."""
    heavy = {"casadi", "numpy", "cvxpy", "matplotlib", "scipy", "distributed", "dask"}
    help_mods = _modules_after("from fsmc_cli.cli import main\n"
                               "try:\n    main(['--help'])\nexcept SystemExit:\n    pass")
    assert "fsmc_cli" in help_mods and not heavy & help_mods
    assert not heavy & _modules_after("import fsmc_sym, fsmc_sym.base.errors")
    used = _modules_after("import fsmc_sym\nfsmc_sym.load_design")
    assert "casadi" in used and not {"cvxpy", "matplotlib", "distributed"} & used


def test_facade_names_resolve():
    for name in fsmc_sym.__all__:
        assert getattr(fsmc_sym, name) is not None, name
    assert set(fsmc_sym.__all__) <= set(dir(fsmc_sym))
    assert fsmc_sym.generate is cg.generate
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        _ = fsmc_sym.no_such_name
