#!/usr/bin/env bash
# Regenerate the committed verification reports of the paper's three examples:
#
#     reports/regenerate.sh            # from anywhere; runs from the repository root
#
# For each X in paper_numerical, paper_arm_step, paper_arm_sine (and each
# examples/tuned_*.toml and examples/counterexample_theorem1*.toml that
# reports/claim_audit.sh committed) it runs
#
#     fsmc report examples/X.toml --out reports/X
#
# Each report is written atomically (a failed run leaves the old one in place).
# Exit status of `fsmc report`: 0 = every check PASS, 1 = some check FAIL or
# UNDECIDED (expected for the paper's examples, whose runs diverge), 2 = bad
# design or arguments. This script fails only when a report was not (re)written.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -x .venv/bin/fsmc ] && ! command -v fsmc >/dev/null 2>&1; then
    PATH="$PWD/.venv/bin:$PATH"
fi
status=0
stamp=$(mktemp)
trap 'rm -f "$stamp"' EXIT
names="paper_numerical paper_arm_step paper_arm_sine"
# the designs committed by reports/claim_audit.sh (fsmc tune): tuned ones and counterexamples
for f in examples/tuned_*.toml examples/counterexample_theorem1*.toml; do
    if [ -e "$f" ]; then names="$names $(basename "$f" .toml)"; fi
done
for name in $names; do
    start=$(date +%s.%N)
    touch "$stamp"
    set +e
    fsmc report "examples/$name.toml" --out "reports/$name"
    rc=$?
    set -e
    secs=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
    # a report was written only if report.json is newer than the start of this run
    if [ "$rc" -gt 1 ] || [ -z "$(find "reports/$name/report.json" -newer "$stamp" 2>/dev/null)" ]
    then
        echo "regenerate.sh: fsmc report failed for $name (exit $rc)" >&2
        status=1
    else
        echo "regenerate.sh: reports/$name written in ${secs} s (fsmc report exit $rc)"
    fi
done
exit "$status"
