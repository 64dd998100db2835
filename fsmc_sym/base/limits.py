"""Every size limit of the toolkit, in one place, and the checks that enforce them.

A design file is data, but some of its numbers decide how much work and memory
a run takes: the state dimension n gives 3^n fuzzy rules per subsystem (10),
``substeps`` the repetitions of the adaptive law (17) per plant step, ``steps``
the length of the stored trajectory. Each such number has a limit here; a value
beyond it is refused before any work with a :class:`~fsmc_sym.base.errors.DesignError`
that names the field, the limit and the value found (exit code 2 in the CLI).

The limits were chosen from measurements on a 2-core machine (see the README,
"Security and limits"): every design inside them loads in well under a second
and simulates with less than about 0.5 GB of memory.

:data:`LIMITS` lists them (name, value, what it bounds, why) for the README table.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fsmc_sym.base.errors import DesignError

__all__ = [
    "Limit",
    "LIMITS",
    "MAX_FILE_BYTES",
    "MAX_NESTING",
    "MAX_NAME_CHARS",
    "MAX_STATES",
    "MAX_TOTAL_RULES",
    "MAX_FULL_G_RULES",
    "MAX_SUBSTEPS",
    "MAX_RK4_SUBSTEPS",
    "MAX_STEPS",
    "MAX_TRAJECTORY_VALUES",
    "MAX_CODEGEN_STEPS",
    "MAX_SAMPLES",
    "MAX_SAMPLE_RULES",
    "MAX_TUNE_RUNS",
    "MAX_TUNE_SAMPLES",
    "MAX_CAMPAIGN_WORK",
    "MAX_DECIMAL_EXPONENT",
    "MAX_DECIMAL_DIGITS",
    "MAX_INT_BITS",
    "check_nesting",
    "check_name",
    "check_strings",
    "check_prefix",
    "check_raw",
    "check_plant",
    "check_steps",
    "check_design",
    "check_verification",
    "check_tune",
    "check_campaign",
]

#: Largest design file read (bytes). A full 729 x 729 G written with 17 digits is
#: 9.6 MiB of TOML, parsed in 1.5 s with 76 MB (bench/bench_limits.py).
MAX_FILE_BYTES = 16 * 1024 * 1024
#: Deepest nesting of tables and arrays in a design file (a design needs 4).
MAX_NESTING = 16
#: Longest design name (characters); it appears in titles, headers and folder names.
MAX_NAME_CHARS = 200
#: Largest state dimension n (= number of fuzzy inputs): 3^10 = 59049 rules per subsystem.
#: It protects the memory of one subsystem's fuzzy basis (10) and Theta_i: 3^n doubles
#: each in every graph and work array (3^10: 0.47 MB per vector), and the n-fold
#: Kronecker product that builds the basis (3^n grows 3 x per state).
MAX_STATES = 10
#: Largest total number of rules over all subsystems (sum of 3^n; 5 x 3^10 = 295245 is
#: the n = 10 chain of bench/designs/chain_n10.toml). It protects the memory that grows
#: with the adaptive state z (one double per rule, plus ghat_i): above all the VM rollout
#: of ``fsmc simulate``, whose mapaccum holds copies of the states (5 x 3^10 rules, 20
#: steps: 1.3 GB max RSS, 3.7 s CPU, ``/usr/bin/time -v fsmc simulate
#: bench/designs/chain_n10.toml --no-figures``; it grows with the horizon too), then the
#: step graphs and code generation (87 MB, ``python bench/bench_codegen.py --memory``).
MAX_TOTAL_RULES = 300_000
#: Largest rule count for a full (dense) G matrix: M^2 entries in the file, M^3 work.
MAX_FULL_G_RULES = 729
#: Largest number of DFLS repetitions per plant step (fuzzy.substeps): each adds a
#: few operations per subsystem to every step's graph.
MAX_SUBSTEPS = 1000
#: Largest ``rk4_substeps`` option of the two_link_arm plant: each adds four
#: evaluations of the arm dynamics to the plant graph.
MAX_RK4_SUBSTEPS = 1000
#: Largest number of closed-loop steps of a simulation (simulation.steps, --steps).
MAX_STEPS = 1_000_000
#: Largest stored trajectory, steps x closed-loop state length (8 bytes each: 40 MB; the
#: CSV, NPZ and figures of ``fsmc simulate`` grow with it: bench/bench_limits.py --maxima).
MAX_TRAJECTORY_VALUES = 5_000_000
#: Largest rollout horizon compiled into C (codegen, the C backend): the generated
#: rollout holds one constant per step, and CasADi's code generation grows faster than
#: the horizon (bench/bench_limits.py: 20 000 steps 0.9 s and 160 MB, 100 000 steps
#: 4.6 s and 1.1 GB).
MAX_CODEGEN_STEPS = 20_000
#: Largest number of random sample points of the verification (verification.samples):
#: about 3.3 kB each (1e5 samples: 460 MB; 1e6 took 3.3 GB).
MAX_SAMPLES = 200_000
#: Largest sampled fit of (11) per subsystem: max(samples, 4 M) points x M = 3^n rules
#: (the dense matrix of the linear program, 8 bytes per entry and the solver's copies).
MAX_SAMPLE_RULES = 20_000_000
#: Largest tune: budget x [tune].samples closed-loop runs (about 1 kB each in memory:
#: 8e4 runs, 210 MB).
MAX_TUNE_RUNS = 500_000
#: Most initial states per tune candidate ([tune].samples): what the objective scores
#: (tuning.objective.MAX_RUNS).
MAX_TUNE_SAMPLES = 1000
#: Largest campaign work per worker process: runs x steps x (rules + n), the rule-steps of
#: the compiled closed loop (bench/bench_limits.py --maxima, campaign_chain_n4 in-process on
#: a 2-core machine at load 8: 2e9 rule-steps took 117 s, 8e8 took 65 s: 1.2e7 per s).
MAX_CAMPAIGN_WORK = 600_000_000
_RULE_STEPS_PER_S = 1.2e7
#: Largest decimal exponent (in magnitude, of the leading digit) of a number in a design
#: file: each number becomes an exact rational, 10^400 is still small; doubles end at
#: about 1e-324 and 1.8e308.
MAX_DECIMAL_EXPONENT = 400
#: Most significant digits of a number in a design file (a double needs 17).
MAX_DECIMAL_DIGITS = 100
#: Integers of a design file: the 64-bit range of TOML.
MAX_INT_BITS = 63


@dataclass(frozen=True)
class Limit:
    """One documented limit (for the README table)."""

    name: str
    value: int
    field: str
    why: str


#: Every limit with the field it bounds and the reason, in README order.
LIMITS: tuple[Limit, ...] = (
    Limit("MAX_FILE_BYTES", MAX_FILE_BYTES, "design file size (bytes)",
          "a full 729 x 729 G with 17 digits is 9.6 MiB of TOML: 1.5 s, 76 MB to parse"),
    Limit("MAX_NESTING", MAX_NESTING, "nesting of tables/arrays", "a design needs 4"),
    Limit("MAX_NAME_CHARS", MAX_NAME_CHARS, "name (characters)",
          "used in titles, C comments and folder names"),
    Limit("MAX_STATES", MAX_STATES, "state dimension n (plant)",
          "3^n rules per subsystem: 59049 at n = 10 (0.47 MB per basis or Theta vector)"),
    Limit("MAX_TOTAL_RULES", MAX_TOTAL_RULES, "sum of 3^n over the subsystems",
          "5 x 3^10 rules (n = 10): VM simulation of 20 steps 1.3 GB; code generation "
          "87 MB (bench/bench_codegen.py --memory)"),
    Limit("MAX_FULL_G_RULES", MAX_FULL_G_RULES, "rules of a full (matrix) G",
          "M^2 numbers in the file, M^3 work to check it"),
    Limit("MAX_SUBSTEPS", MAX_SUBSTEPS, "fuzzy.substeps",
          "the repetitions of (17) are unrolled into every step's graph"),
    Limit("MAX_RK4_SUBSTEPS", MAX_RK4_SUBSTEPS, "plant.options.rk4_substeps",
          "unrolled into the plant graph"),
    Limit("MAX_STEPS", MAX_STEPS, "simulation.steps, --steps", "length of a run"),
    Limit("MAX_TRAJECTORY_VALUES", MAX_TRAJECTORY_VALUES,
          "steps x closed-loop state length",
          "the stored trajectory (40 MB) and its CSV, NPZ and figures"),
    Limit("MAX_CODEGEN_STEPS", MAX_CODEGEN_STEPS, "steps of codegen / --backend c",
          "one C constant per step in the rollout; 20 000 steps: 0.9 s and 160 MB, "
          "100 000: 4.6 s and 1.1 GB"),
    Limit("MAX_SAMPLES", MAX_SAMPLES, "verification.samples",
          "sample points in Omega, about 3.3 kB each: 1e5 samples 460 MB"),
    Limit("MAX_SAMPLE_RULES", MAX_SAMPLE_RULES, "max(samples, 4 M) x M (verify, report)",
          "the dense matrix of the sampled fit of (11), per subsystem"),
    Limit("MAX_TUNE_RUNS", MAX_TUNE_RUNS, "budget x [tune].samples",
          "closed-loop runs of a tune, about 1 kB each: 8e4 runs 210 MB"),
    Limit("MAX_TUNE_SAMPLES", MAX_TUNE_SAMPLES, "[tune].samples",
          "runs per candidate scored by the tune objective"),
    Limit("MAX_CAMPAIGN_WORK", MAX_CAMPAIGN_WORK, "runs x steps x (rules + n) per worker",
          "compiled closed loop, in-process at load 8: 2e9 rule-steps 117 s, 8e8 65 s"),
    Limit("MAX_DECIMAL_EXPONENT", MAX_DECIMAL_EXPONENT, "decimal exponent of a number",
          "each number is an exact rational: 1e-999999999 would need 10^999999999"),
    Limit("MAX_DECIMAL_DIGITS", MAX_DECIMAL_DIGITS, "significant digits of a number",
          "a double needs 17"),
    Limit("MAX_INT_BITS", MAX_INT_BITS, "bits of an integer (abs < 2^63)",
          "the 64-bit integers of TOML"),
)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _too_big(field: str, value: int, limit: int, what: str = "") -> DesignError:
    extra = f" ({what})" if what else ""
    return DesignError(f"{field} must be <= {limit}{extra}, got {value}; see 'Security and "
                       f"limits' in the README")


def check_nesting(obj: Any, where: str = "design") -> None:
    """Refuse tables/arrays nested deeper than :data:`MAX_NESTING` (iterative walk)."""
    stack: list[tuple[Any, int]] = [(obj, 1)]
    while stack:
        cur, depth = stack.pop()
        if depth > MAX_NESTING:
            raise DesignError(f"{where}: tables and arrays are nested more than {MAX_NESTING} "
                              f"levels deep (a design file needs 4)")
        if isinstance(cur, Mapping):
            stack.extend((v, depth + 1) for v in cur.values()
                         if isinstance(v, (Mapping, list, tuple)))
        elif isinstance(cur, (list, tuple)):
            stack.extend((v, depth + 1) for v in cur if isinstance(v, (Mapping, list, tuple)))


#: Characters refused in every string and key of a design file: C0 controls but tab and
#: newline, DEL, C1 controls, and the bidirectional controls that reorder text as shown
#: (Trojan Source: U+061C, U+200E/F, U+202A-U+202E, U+2066-U+2069).
_BAD_CHARS = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u061c\u200e\u200f"
                        "\u202a-\u202e\u2066-\u2069]")


def check_strings(raw: Any, where: str = "") -> None:
    """Refuse control and bidi characters in every string and key, naming the field.

    Raises
    ------
    DesignError
        ``<field> must not contain control or bidirectional characters, got U+XXXX``.
    """
    stack: list[tuple[Any, str]] = [(raw, where)]
    while stack:
        cur, path = stack.pop()
        if isinstance(cur, str):
            m = _BAD_CHARS.search(cur)
            if m is not None:
                raise DesignError(f"{path or 'string'} must not contain control or "
                                  f"bidirectional characters, got U+{ord(m.group(0)):04X} "
                                  f"({m.group(0)!r}) at character {m.start()}")
        elif isinstance(cur, Mapping):
            for k, v in cur.items():
                sub = f"{path}.{k}" if path else str(k)
                m = _BAD_CHARS.search(str(k))
                if m is not None:
                    raise DesignError(f"the key {str(k)!r} (in {path or 'the top table'}) "
                                      f"must not contain control or bidirectional characters, "
                                      f"got U+{ord(m.group(0)):04X}")
                stack.append((v, sub))
        elif isinstance(cur, (list, tuple)):
            one = path == "subsystems"
            stack.extend((v, f"{path}[{j + 1 if one else j}]") for j, v in enumerate(cur))


_C_KEYWORDS = frozenset((
    "auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else",
    "enum", "extern", "float", "for", "goto", "if", "inline", "int", "long", "register",
    "restrict", "return", "short", "signed", "sizeof", "static", "struct", "switch", "typedef",
    "union", "unsigned", "void", "volatile", "while", "_Bool", "_Complex", "_Imaginary"))


def check_prefix(prefix: Any, field: str = "codegen.prefix") -> str:
    """The C prefix of the generated functions, checked where the design is loaded.

    Every generated name is ``<prefix>_<role>`` and is also a CasADi Function name, so
    the prefix must be an ASCII C identifier of at most 40 characters that starts with a
    letter, is not a C keyword, does not start with ``casadi``, holds no ``__`` and does
    not end with ``_`` (CasADi refuses consecutive underscores, e.g. ``ctl__step``).

    Raises
    ------
    DesignError
        Naming the field, the rule and the value.
    """
    if not isinstance(prefix, str):
        raise DesignError(f"{field} must be a string, got {type(prefix).__name__}")
    ok = (re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,39}", prefix) is not None
          and "__" not in prefix and not prefix.endswith("_") and prefix not in _C_KEYWORDS
          and not prefix.lower().startswith("casadi"))
    if not ok:
        raise DesignError(f"{field} must be a C identifier of letters, digits and single "
                          f"underscores: starting with a letter, not ending with '_', no "
                          f"'__', at most 40 characters, not a C keyword, not starting with "
                          f"'casadi' (it prefixes C and CasADi names such as <prefix>_step); "
                          f"got {prefix!r}")
    return prefix


def check_name(value: str) -> str:
    """The design name, refused if too long or holding control characters."""
    if len(value) > MAX_NAME_CHARS:
        raise DesignError(f"name must have at most {MAX_NAME_CHARS} characters, got "
                          f"{len(value)}")
    bad = [c for c in value if (ord(c) < 32 and c not in "\t\n") or 0x7f <= ord(c) < 0xa0]
    if bad:
        raise DesignError(f"name must not contain control characters (other than tab and "
                          f"newline), got {bad[0]!r} in {value[:40]!r}")
    return value


def _fuzzy_tables(raw: Mapping[str, Any]) -> list[tuple[str, Any]]:
    out = [("fuzzy", raw.get("fuzzy"))]
    subs = raw.get("subsystems")
    if isinstance(subs, Sequence) and not isinstance(subs, (str, bytes)):
        for i, s in enumerate(subs):
            if isinstance(s, Mapping):
                out.append((f"subsystems[{i + 1}].fuzzy", s.get("fuzzy")))
    return [(p, t) for p, t in out if isinstance(t, Mapping)]


def check_raw(raw: Mapping[str, Any]) -> None:
    """Limits that can be checked on the parsed file before any plant is built.

    Only well-typed values are checked here (a value of the wrong type is left to
    the field validators, which say what is expected).

    Raises
    ------
    DesignError
        Naming the field, the limit and the value.
    """
    if not isinstance(raw, Mapping):
        return
    check_strings(raw)
    sim = raw.get("simulation")
    if isinstance(sim, Mapping) and _is_int(sim.get("steps")) and sim["steps"] > MAX_STEPS:
        raise _too_big("simulation.steps", sim["steps"], MAX_STEPS)
    for path, tbl in _fuzzy_tables(raw):
        v = tbl.get("substeps")
        if _is_int(v) and v > MAX_SUBSTEPS:
            raise _too_big(f"{path}.substeps", v, MAX_SUBSTEPS)
    plant = raw.get("plant")
    if isinstance(plant, Mapping) and isinstance(plant.get("options"), Mapping):
        opts = plant["options"]
        if "Ts" in opts:
            raise DesignError("plant.options.Ts: the sampling time is simulation.Ts (given to "
                              "every plant), not a plant option; remove it from "
                              "plant.options")
        v = opts.get("rk4_substeps")
        if _is_int(v) and v > MAX_RK4_SUBSTEPS:
            raise _too_big("plant.options.rk4_substeps", v, MAX_RK4_SUBSTEPS)
        if plant.get("name") == "chain":
            m, r = opts.get("subsystems", 2), opts.get("order", 2)
            if _is_int(m) and _is_int(r) and m >= 1 and r >= 1 and m * r > MAX_STATES:
                raise DesignError(f"plant.options: the chain plant has n = subsystems x order "
                                  f"= {m} x {r} = {m * r} states, more than the limit "
                                  f"{MAX_STATES} (3^n fuzzy rules per subsystem); see "
                                  f"'Security and limits' in the README")
    ver = raw.get("verification")
    if isinstance(ver, Mapping) and _is_int(ver.get("samples")) and \
            ver["samples"] > MAX_SAMPLES:
        raise _too_big("verification.samples", ver["samples"], MAX_SAMPLES)
    subs = raw.get("subsystems")
    if isinstance(subs, Sequence) and not isinstance(subs, (str, bytes)):
        if len(subs) > MAX_STATES:
            raise _too_big("the number of [[subsystems]]", len(subs), MAX_STATES,
                           "each subsystem has at least one state")
        for i, s in enumerate(subs):
            G = s.get("G") if isinstance(s, Mapping) else None
            if isinstance(G, list) and G and isinstance(G[0], list) and \
                    len(G) > MAX_FULL_G_RULES:
                raise _too_big(f"subsystems[{i + 1}].G (a full matrix: rows)", len(G),
                               MAX_FULL_G_RULES, "use a scalar or a diagonal for more rules")


def check_plant(n: int, m: int) -> None:
    """Limits on the plant's size (n states, m subsystems: m 3^n rules in all)."""
    if n > MAX_STATES:
        raise DesignError(f"plant: the state dimension n must be <= {MAX_STATES} (3^n fuzzy "
                          f"rules per subsystem), got n = {n}; see 'Security and limits' in "
                          f"the README")
    total = m * 3 ** n
    if total > MAX_TOTAL_RULES:
        raise DesignError(f"plant: {m} subsystems x 3^{n} rules = {total} rules in all, more "
                          f"than the limit {MAX_TOTAL_RULES}; see 'Security and limits' in "
                          f"the README")


def check_steps(steps: int, state_size: int, *, field: str = "simulation.steps",
                codegen: bool = False) -> None:
    """Limits on a horizon: :data:`MAX_STEPS`, the stored trajectory, and for C code
    :data:`MAX_CODEGEN_STEPS`."""
    if steps > MAX_STEPS:
        raise _too_big(field, steps, MAX_STEPS)
    if steps * state_size > MAX_TRAJECTORY_VALUES:
        raise DesignError(f"{field} = {steps} with a closed-loop state of {state_size} values "
                          f"stores {steps * state_size} values, more than the limit "
                          f"{MAX_TRAJECTORY_VALUES} (8 bytes each); use at most "
                          f"{MAX_TRAJECTORY_VALUES // state_size} steps")
    if codegen and steps > MAX_CODEGEN_STEPS:
        raise _too_big(field, steps, MAX_CODEGEN_STEPS,
                       "the limit of the generated C rollout; the compiled demo runs any "
                       "horizon with --steps")


def check_design(design: Any) -> None:
    """Limits of a validated design (its horizon against its state size)."""
    nw = 2 * design.n + sum(1 + s.fuzzy.n_rules for s in design.subsystems)
    check_steps(design.steps, nw)


def check_verification(design: Any) -> None:
    """The size of the sampled fit of (11) of ``fsmc verify`` / ``report``, before it starts:
    max(samples, 4 M) points x M rules per subsystem at most :data:`MAX_SAMPLE_RULES`.

    Raises
    ------
    DesignError
        With the estimate in bytes of the dense matrix.
    """
    samples = int(design.verification.samples)
    for i, s in enumerate(design.subsystems, 1):
        M = int(s.fuzzy.n_rules)
        pts = max(samples, 4 * M)
        if pts * M > MAX_SAMPLE_RULES:
            raise DesignError(
                f"verification: subsystem {i} has M = {M} rules, so the sampled fit of (11) "
                f"uses max(samples = {samples}, 4 M) = {pts} points x {M} rules = {pts * M} "
                f"entries (about {pts * M * 8 / 1e9:.1f} GB dense, before the solver's "
                f"copies), more than MAX_SAMPLE_RULES = {MAX_SAMPLE_RULES}; see 'Security "
                f"and limits' in the README")


def check_tune(budget: int, samples: int, steps: int = 1, rules: int = 0, n: int = 0,
               workers: int = 1) -> None:
    """The size of a tune before it starts: budget x samples runs at most
    :data:`MAX_TUNE_RUNS` (about 1 kB each held), and their work, runs x steps x
    (rules + n), at most :data:`MAX_CAMPAIGN_WORK` per worker (as a campaign's).

    Raises
    ------
    DesignError
        Naming both settings and the memory or time estimate.
    """
    runs = int(budget) * int(samples)
    if runs > MAX_TUNE_RUNS:
        raise DesignError(f"tune: --budget (or [tune].budget) = {budget} candidates x "
                          f"[tune].samples = {samples} runs each = {runs} closed-loop runs "
                          f"(about {runs * 1e3 / 1e9:.1f} GB held), more than MAX_TUNE_RUNS = "
                          f"{MAX_TUNE_RUNS}; lower one of them")
    work = runs * int(steps) * (int(rules) + int(n))
    top = MAX_CAMPAIGN_WORK * max(1, int(workers))
    if work > top:
        raise DesignError(f"tune: {budget} candidates x {samples} runs x {steps} steps x "
                          f"({rules} rules + n = {n}) = {work:.3g} rule-steps, more than "
                          f"MAX_CAMPAIGN_WORK = {MAX_CAMPAIGN_WORK:.3g} x "
                          f"{max(1, int(workers))} worker(s) (about "
                          f"{work / _RULE_STEPS_PER_S / max(1, int(workers)):.0f} s); lower "
                          f"--budget or [tune].samples, or use more --workers")


def check_campaign(runs: int, steps: int, rules: int, n: int, workers: int) -> None:
    """The work of a campaign before it starts: runs x steps x (rules + n) at most
    :data:`MAX_CAMPAIGN_WORK` per worker process.

    Raises
    ------
    DesignError
        With the work, the limit and the time it would take at the measured rate.
    """
    work = int(runs) * int(steps) * (int(rules) + int(n))
    top = MAX_CAMPAIGN_WORK * max(1, int(workers))
    if work > top:
        raise DesignError(f"campaign: {runs} runs x {steps} steps x ({rules} rules + n = {n}) "
                          f"= {work:.3g} rule-steps, more than MAX_CAMPAIGN_WORK = "
                          f"{MAX_CAMPAIGN_WORK:.3g} x {max(1, int(workers))} worker(s) (about "
                          f"{work / _RULE_STEPS_PER_S / max(1, int(workers)):.0f} s at the "
                          f"measured rate); use fewer samples or steps, or more --workers")
