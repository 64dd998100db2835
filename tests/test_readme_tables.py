"""The README's performance table is regenerated from bench/ (issue 21): it equals what
bench/readme_tables.py renders from the committed sidecars bench/results_*.json, --check
exits 1 when it is stale, and the sidecars are what the benchmarks' helper writes."""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest
from conftest import REPO_ROOT

BENCH = REPO_ROOT / "bench"


def _module(name: str):
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(BENCH))


@pytest.fixture(scope="module")
def rt():
    return _module("readme_tables")


@pytest.fixture(scope="module")
def results():
    return _module("_results")


def test_readme_table_equals_the_committed_sidecars(rt):
    """The block between the markers is exactly render(committed sidecars), and every
    benchmark of the table has a committed sidecar with at least one row."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    docs = rt._load(BENCH)
    missing = [n for n, d in docs.items() if d is None or not d["rows"]]
    assert not missing, f"no committed sidecar (or no rows) for {missing}"
    block = rt.render(docs)
    assert block in text, "README.md's performance table is stale: run python " \
                          "bench/readme_tables.py"
    for doc in docs.values():
        for r in doc["rows"]:                     # every row with its command
            assert f"| {rt._esc(r['target'])} |" in block
        assert f"`{doc['command']}`" in block and doc["command"].startswith("python bench/")
    assert rt.main(["--check"]) == 0


def test_check_exits_1_when_stale_and_rewrite_fixes_it(rt, results, tmp_path, capsys):
    bench = tmp_path / "bench"
    bench.mkdir()
    for name, _area, script in rt.BENCHES:
        results.write_results(name, [[f"{name} target | with a pipe", "0.5 s", "PASS"]],
                              beside=bench / "results.md", command=f"python {script}")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n\n{rt.BEGIN}\n| old | table |\n{rt.END}\n\noutro\n",
                      encoding="utf-8")
    args = ["--readme", str(readme), "--bench", str(bench)]
    assert rt.main([*args, "--check"]) == 1
    assert "stale" in capsys.readouterr().err
    assert rt.main(args) == 0
    text = readme.read_text(encoding="utf-8")
    assert text.startswith("intro\n\n") and text.endswith("\n\noutro\n")
    assert "| old | table |" not in text
    assert "| tune | tune target \\| with a pipe | 0.5 s | PASS | `python bench/bench_tune.py` |" \
        in text
    assert rt.main([*args, "--check"]) == 0
    # a new measurement makes the README stale again
    doc = json.loads((bench / "results_campaign.json").read_text(encoding="utf-8"))
    doc["rows"][0]["measured"] = "1.00x (a new run)"
    (bench / "results_campaign.json").write_text(json.dumps(doc), encoding="utf-8")
    assert rt.main([*args, "--check"]) == 1
    assert rt.main(args) == 0 and "1.00x (a new run)" in readme.read_text(encoding="utf-8")


def test_missing_markers_or_sidecars(rt, tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n", encoding="utf-8")
    assert rt.main(["--readme", str(readme), "--bench", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "perf:begin" in err and "found none" in err
    # no sidecar at all: each benchmark says it was not measured, naming its command
    block = rt.render({name: None for name, *_ in rt.BENCHES})
    for _name, _area, script in rt.BENCHES:
        assert f"not measured | -- | `python {script}` |" in block
    (tmp_path / "results_tune.json").write_text("[1, 2]", encoding="utf-8")
    readme.write_text(f"{rt.BEGIN}\n{rt.END}\n", encoding="utf-8")
    assert rt.main(["--readme", str(readme), "--bench", str(tmp_path)]) == 2
    assert "results_tune.json" in capsys.readouterr().err


def test_sidecar_round_trip_and_table_rows(results, tmp_path, monkeypatch):
    md = ("# x\n\n| target | measured | verdict |\n|---|---|---|\n"
          "| a <= 1 s | 0.5 s \\| fast | PASS |\n| b | 2 | FAIL |\n\ntext\n")
    rows = results.table_rows(md, results.FIELDS)
    assert rows == [{"target": "a <= 1 s", "measured": "0.5 s | fast", "verdict": "PASS"},
                    {"target": "b", "measured": "2", "verdict": "FAIL"}]
    with pytest.raises(ValueError, match="no Markdown table"):
        results.table_rows(md, ("command",))
    monkeypatch.setattr(sys, "argv", [str(BENCH / "bench_x.py"), "--quick"])
    assert results.command_line() == "python bench/bench_x.py --quick"
    out = tmp_path / "results.md"
    p = results.write_results("x", [[r[k] for k in results.FIELDS] for r in rows], beside=out)
    assert p == tmp_path / "results_x.json"
    doc = results.read_results(p)
    assert doc["command"] == "python bench/bench_x.py --quick"
    assert [r["verdict"] for r in doc["rows"]] == ["PASS", "FAIL"]
    assert len(doc["load_average"]) == 3
    with pytest.raises(ValueError, match="3 fields"):
        results.write_results("y", [["only", "two"]], beside=out)
