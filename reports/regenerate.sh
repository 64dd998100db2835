#!/usr/bin/env bash
# Regenerate the committed verification reports of the paper's three examples:
#
#     reports/regenerate.sh            # from anywhere; runs from the repository root
#     reports/regenerate.sh --c-only   # only the generated C of each report (reports/X/c/)
#
# For each X in paper_numerical, paper_arm_step, paper_arm_sine, the certified design of the
# README's quick start (certified_paper_numerical_cube), the tuned designs
# (issue 17: tuned_paper_numerical_cube, tuned_paper_numerical_cube_gao,
# tuned_paper_arm_step, tuned_paper_arm_sine, and any further examples/tuned_*.toml)
# and each committed examples/counterexample_theorem1*.toml (examples/ is edited by
# hand; reports/claim_audit.sh writes only under reports/claim_audit/) it runs
#
#     fsmc report examples/X.toml --out reports/X
#
# The generated C in reports/X/c/ is not tracked by git (an artefact, see
# reports/README.md): a full run writes it with the report; --c-only writes just it,
# with `fsmc codegen examples/X.toml --out reports/X/c --no-compile` (seconds; the
# sources are byte-identical to those of a full run, manifest.json differs by the
# compile fields and the times; `make -C reports/X/c` builds them).
#
# Each report is written atomically (a failed run leaves the old one in place).
# Exit status of `fsmc report`: 0 = every check PASS, 1 = some check FAIL or
# UNDECIDED (expected for the paper's examples, whose runs diverge), 2 = bad
# design or arguments. This script fails only when a report was not (re)written.
set -euo pipefail
c_only=0
case "${1:-}" in
    "") ;;
    --c-only) c_only=1 ;;
    *) echo "regenerate.sh: unknown argument '$1' (expected none or --c-only)" >&2; exit 2 ;;
esac
cd "$(dirname "$0")/.."
if [ -x .venv/bin/fsmc ] && ! command -v fsmc >/dev/null 2>&1; then
    PATH="$PWD/.venv/bin:$PATH"
fi
status=0
stamp=$(mktemp)
trap 'rm -f "$stamp"' EXIT
names="paper_numerical paper_arm_step paper_arm_sine certified_paper_numerical_cube"
# the tuned designs (one report each into reports/<name>/); a missing one is an error
tuned="tuned_paper_numerical_cube tuned_paper_numerical_cube_gao tuned_paper_arm_step"
tuned="$tuned tuned_paper_arm_sine"
for name in $tuned; do
    if [ ! -e "examples/$name.toml" ]; then
        echo "regenerate.sh: examples/$name.toml is missing" >&2
        status=1
    fi
    names="$names $name"
done
# further tuned designs and the committed counterexamples
for f in examples/tuned_*.toml examples/counterexample_theorem1*.toml; do
    name=$(basename "$f" .toml)
    case " $names " in *" $name "*) continue ;; esac
    if [ -e "$f" ]; then names="$names $name"; fi
done
if [ "$c_only" = 1 ]; then
    for name in $names; do
        if fsmc codegen "examples/$name.toml" --out "reports/$name/c" --no-compile >/dev/null
        then
            echo "regenerate.sh: reports/$name/c written"
        else
            echo "regenerate.sh: fsmc codegen failed for $name" >&2
            status=1
        fi
    done
    exit "$status"
fi
for name in $names; do
    start=$(date +%s.%N)
    touch "$stamp"
    set +e
    fsmc report "examples/$name.toml" --out "reports/$name" --no-timings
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
