"""Tuning and the Theorem 1 claim audit (``fsmc tune``): above fsmc_sym and verification.

Searches the controller parameters of a design (the ``[tune]`` table) for a
design that converges over a campaign of initial states (ranked by the closed
loop, the paper's hypotheses recorded beside), and audits Theorem 1 over every
candidate it evaluated.

Modules: :mod:`~tuning.space` (the ``[tune]`` table), :mod:`~tuning.params`
(candidate designs), :mod:`~tuning.hypotheses` (the checks),
:mod:`~tuning.objective` (the rank), :mod:`~tuning.search`
(seeded differential evolution), :mod:`~tuning.finalists` (fsmc verify of the
best), :mod:`~tuning.audit` (contingency tables,
outcome maps), :mod:`~tuning.writer` (design -> TOML), :mod:`~tuning.command`
(``fsmc tune``).
"""

from __future__ import annotations

from .audit import claim_audit, contingency, counterexample_candidates, plot_outcome_maps
from .command import TuneResult, candidate_design, resolve_space, run_tune, tune_design
from .finalists import FINALISTS, VerifyCache
from .hypotheses import THEOREM1_HYPOTHESES, TUNE_HYPOTHESES
from .objective import Score, rank_key, score
from .params import apply_params, with_switching
from .search import Candidate, TuneRun, initial_states, search
from .space import Range, TuneSpace, default_space, load_space, space_from_table
from .writer import design_to_toml, write_design

__all__ = [
    "claim_audit", "contingency", "counterexample_candidates", "plot_outcome_maps",
    "TuneResult", "candidate_design", "resolve_space", "run_tune", "tune_design",
    "FINALISTS", "VerifyCache", "THEOREM1_HYPOTHESES", "TUNE_HYPOTHESES", "Score", "score",
    "rank_key", "apply_params",
    "with_switching", "Candidate", "TuneRun", "initial_states", "search", "Range",
    "TuneSpace", "default_space", "load_space", "space_from_table", "design_to_toml",
    "write_design",
]
