"""Writes the hostile design files of this folder (run: python tests/hostile/make_corpus.py).

Each file is one broken or hostile input; ``cases.toml`` beside it says which
command runs it, the expected exit code and a fragment of the expected message.
The files are committed; this script documents how they were made (several are
not text, so they could not be written by hand).
"""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent

BASE = """name = "@NAME@"

[plant]
name = "chain"
options = { subsystems = @M@, order = @R@, coupling = 0.2 }

[simulation]
Ts = 0.1
steps = @STEPS@
x0 = @X0@

[fuzzy]
membership = "gaussian"
phi = 1.0
substeps = @SUBSTEPS@
@SUBS@@EXTRA@"""

SUB = """
[[subsystems]]
C = @C@
a = @A@
reference = { kind = "constant", value = 0.1 }
bbar = 1.25
alpha = 0.01
beta = 0.1
G = @G@
eps_h = 0.01
k1 = 0.2
k2 = 0.2
switching = "sat"
boundary_layer = 0.2
"""


def design(name: str = "hostile", m: int = 2, r: int = 1, steps: int = 20, substeps: int = 1,
           G: str = "1.0", extra: str = "", subs: int | None = None,
           sub_extra: str = "") -> str:
    """TOML text of a small, valid chain design with the given changes."""
    C = "[1.0]" if r == 1 else "[" + ", ".join(["0.5"] * (r - 1) + ["1.0"]) + "]"
    A = "[-0.5]" if r == 1 else "[" + ", ".join(["0.01"] * r) + "]"
    body = "".join(SUB.replace("@C@", C).replace("@A@", A).replace("@G@", G)
                   + (sub_extra if i == 1 else "") for i in range(m if subs is None else subs))
    return (BASE.replace("@NAME@", name).replace("@M@", str(m)).replace("@R@", str(r))
            .replace("@STEPS@", str(steps)).replace("@X0@", "[" + ", ".join(["0.2"] * (m * r))
                                                      + "]")
            .replace("@SUBSTEPS@", str(substeps)).replace("@SUBS@", body)
            .replace("@EXTRA@", extra))


def plant_module(spec: str) -> str:
    return design().replace('name = "chain"\noptions = { subsystems = 2, order = 1, '
                            'coupling = 0.2 }', f'module = "{spec}"')


def _format_cases(ok: str) -> dict[str, bytes]:
    """Encodings, binary content, nesting, sizes and number ranges."""
    files: dict[str, bytes] = {}
    files["valid.toml"] = ok.encode()
    # encodings and binary content
    files["latin1.toml"] = ok.replace('name = "hostile"',
                                      'name = "hostile"\ndescription = "caf\u00e9"'
                                      ).encode("latin-1")
    files["utf16.toml"] = ok.encode("utf-16")
    files["utf16le_nobom.toml"] = ok.encode("utf-16-le")
    files["bom.toml"] = b"\xef\xbb\xbf" + ok.encode()
    files["binary.toml"] = bytes(range(256)) * 4
    files["empty.toml"] = b""
    files["not_toml.toml"] = b"this is not = = toml\n"
    # nesting
    files["nesting_1000.toml"] = ("x = " + "[" * 1000 + "]" * 1000 + "\n").encode()
    files["nesting_50.toml"] = ("x = " + "[" * 50 + "]" * 50 + "\n").encode()
    files["nesting_inline_1000.toml"] = ("x = " + "{a = " * 1000 + "1" + "}" * 1000
                                         + "\n").encode()
    # sizes
    files["rules_3pow20.toml"] = design(m=20, r=1).encode()
    files["subsystems_100.toml"] = design(m=2, subs=100).encode()
    files["n12.toml"] = design(m=4, r=3).encode()
    files["rules_total.toml"] = design(m=10, r=1).encode()
    files["substeps_1e9.toml"] = design(substeps=10 ** 9).encode()
    files["substeps_override.toml"] = design(sub_extra="fuzzy = { substeps = 5000 }\n").encode()
    files["rk4_substeps_1e6.toml"] = ok.replace(
        'name = "chain"\noptions = { subsystems = 2, order = 1, coupling = 0.2 }',
        'name = "two_link_arm"\noptions = { discretization = "rk4", rk4_substeps = 1000000 }'
    ).encode()
    files["steps_1e9.toml"] = design(steps=10 ** 9).encode()
    files["steps_1e23.toml"] = design(steps=10 ** 18).encode()
    files["trajectory_too_long.toml"] = design(m=2, r=3, steps=900_000).encode()
    files["full_G_730.toml"] = design(G="[" + ", ".join(["[1.0]"] * 730) + "]").encode()
    files["samples_1e9.toml"] = design(extra="\n[verification]\nsamples = 1000000000\n"
                                       ).encode()
    files["name_long.toml"] = design(name="n" * 300).encode()
    files["name_nul.toml"] = design(name="a\\u0000b").encode()
    files["name_escape_seq.toml"] = design(name="\\u001b[31mred").encode()
    # numbers at the ends of the float range
    files["phi_underflow.toml"] = ok.replace("phi = 1.0", "phi = 5e-324").encode()
    return files


def _swaps() -> dict[str, tuple[str, str]]:
    """(old, new) text swaps of the valid design: wrong types, shapes and names."""
    # wrong types and shapes, through the whole command line
    swaps = {
        "steps_string.toml": ("steps = 20", 'steps = "20; rm -rf /"'),
        "steps_float.toml": ("steps = 20", "steps = 20.5"),
        "steps_bool.toml": ("steps = 20", "steps = true"),
        "steps_negative.toml": ("steps = 20", "steps = -5"),
        "ts_nan.toml": ("Ts = 0.1", "Ts = nan"),
        "ts_inf.toml": ("Ts = 0.1", "Ts = inf"),
        "x0_table.toml": ("x0 = [0.2, 0.2]", "x0 = { a = 1 }"),
        "x0_nested.toml": ("x0 = [0.2, 0.2]", "x0 = [[0.2], [0.2]]"),
        "plant_string.toml": ('[plant]\nname = "chain"\noptions = { subsystems = 2, order = 1, '
                              'coupling = 0.2 }', 'plant = "chain"'),
        "plant_unknown.toml": ('name = "chain"', 'name = "__import__(\'os\').system(\'id\')"'),
        "option_injection.toml": ("coupling = 0.2", 'coupling = "__import__(\'os\')"'),
        "membership_unknown.toml": ('membership = "gaussian"', 'membership = "eval"'),
        "reference_kind_code.toml": ('kind = "constant"', 'kind = "expression"'),
        "unknown_top_key.toml": ('name = "hostile"', 'name = "hostile"\n__class__ = 1'),
        "duplicate_key.toml": ('name = "hostile"', 'name = "hostile"\nname = "again"'),
        "prefix_injection.toml": ("substeps = 1\n", 'substeps = 1\n\n[codegen]\nprefix = '
                                  '"x; system(\\"id\\"); int y"\n'),
    }
    # round two (issue 19): unbounded numbers, control and bidi characters, names CasADi
    # refuses, a plant option that is not one, parameter aliases
    swaps.update({
        "eps_h_tiny.toml": ("eps_h = 0.01", "eps_h = 1e-999999999"),
        "eps_h_huge_exponent.toml": ("eps_h = 0.01", "eps_h = 1e+999999999"),
        "k1_many_digits.toml": ("k1 = 0.2", "k1 = 0." + "2" * 500),
        "steps_10pow400.toml": ("steps = 20", "steps = 1" + "0" * 400),
        "name_bidi.toml": ('name = "hostile"', 'name = "abc\u202Edcba"'),
        "name_isolate.toml": ('name = "hostile"', 'name = "x\u2066y"'),
        "description_esc.toml": ('name = "hostile"',
                                 'name = "hostile"\ndescription = "\\u001b[2Jcleared"'),
        "description_nul.toml": ('name = "hostile"',
                                 'name = "hostile"\ndescription = "a\\u0000b"'),
        "key_control.toml": ('name = "hostile"', 'name = "hostile"\n"a\\u0007b" = 1'),
        "reference_kind_bidi.toml": ('kind = "constant"', 'kind = "constant\u202E"'),
        "prefix_trailing_underscore.toml": ("substeps = 1\n",
                                            'substeps = 1\n\n[codegen]\nprefix = "ctl_"\n'),
        "prefix_double_underscore.toml": ("substeps = 1\n",
                                          'substeps = 1\n\n[codegen]\nprefix = "a__b"\n'),
        "prefix_leading_underscore.toml": ("substeps = 1\n",
                                           'substeps = 1\n\n[codegen]\nprefix = "_ctl"\n'),
        "plant_option_ts.toml": ("coupling = 0.2 }", "coupling = 0.2, Ts = 0.1 }"),
        "tune_alias.toml": ("substeps = 1\n", 'substeps = 1\n\n[tune]\n"k1[1]" = [0.1, 1.0]\n'
                                              '"k1[01]" = [5.0, 6.0]\n'),
        "tune_budget_samples.toml": ("substeps = 1\n", "substeps = 1\n\n[tune]\nk1 = [0.1, 1.0]"
                                                       "\nsamples = 100000000\n"),
    })
    return swaps


def _work_cases(ok: str) -> dict[str, bytes]:
    """Tune and campaign tables with too much work, aliases, and plant modules."""
    files: dict[str, bytes] = {}
    files["tune_samples.toml"] = design(extra="\n[tune]\nk1 = [0.1, 1.0]\nsamples = 1001\n"
                                        ).encode()
    files["tune_work.toml"] = design(steps=100_000, extra="\n[tune]\nk1 = [0.1, 1.0]\n"
                                                         "samples = 10\n").encode()
    files["samples_too_many_points.toml"] = design(
        m=2, r=3, extra="\n[verification]\nsamples = 100000\n").encode()
    campaign = ("\n[campaign]\nsamples = 20\nsampling = \"lhs\"\n"
                "x0_lower = [-0.5, -0.5]\nx0_upper = [0.5, 0.5]\n\n[campaign.parameters]\n")
    files["campaign_valid.toml"] = (ok + campaign + "k2 = [0.1, 0.3]\n").encode()
    files["campaign_alias.toml"] = (ok + campaign + 'k1 = [0.1, 0.3]\n"k1[1]" = [5.0, 6.0]\n'
                                    ).encode()
    files["campaign_alias_zero.toml"] = (ok + campaign + '"k1[1]" = [0.1, 0.3]\n'
                                         '"k1[01]" = [5.0, 6.0]\n').encode()
    files["campaign_work.toml"] = (ok.replace("steps = 20", "steps = 200000") + campaign.replace(
        "samples = 20", "samples = 5000000") + "k2 = [0.1, 0.3]\n").encode()
    # plant modules: never imported without --allow-plant-module
    for spec in ("this:s", "time:sleep", "sys:exit", "builtins:input", "os:system",
                 "math:sqrt", "evil_fsmc_plant:make"):
        files[f"module_{spec.replace(':', '_')}.toml"] = plant_module(spec).encode()
    return files


def main() -> None:
    ok = design()
    files = _format_cases(ok)
    for fname, (a, b) in _swaps().items():
        if a not in ok:
            raise SystemExit(f"make_corpus: swap {fname!r} does not match the valid design")
        files[fname] = ok.replace(a, b, 1).encode()
    files.update(_work_cases(ok))
    for name, data in files.items():
        (HERE / name).write_bytes(data)


if __name__ == "__main__":
    main()
