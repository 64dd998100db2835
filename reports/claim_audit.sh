#!/usr/bin/env bash
# Does Theorem 1 hold? Tune the paper's examples and audit the claim (`fsmc tune`):
#
#     reports/claim_audit.sh          # from anywhere; runs from the repository root
#
# Scenarios: the numerical example (Sec. 5.1) in both readings of its radical
# (root = "cbrt", "cube") and both arm scenarios (Sec. 5.2, step and sine) with the
# paper's discretization (23), Euler and RK4. For each scenario X it writes the
# design variant to reports/claim_audit/designs/X.toml (the example file with only
# the plant option changed) and runs
#
#     fsmc tune reports/claim_audit/designs/X.toml --out reports/claim_audit/X \
#          --budget $BUDGET --seed $SEED
#
# (default search space, see tuning/space.py: default_space), into a temporary
# folder swapped into place when complete. Then, under reports/claim_audit/ only:
#   * reports/claim_audit/tuned/tuned_X.toml  <- best.toml, only when the tune's status is
#                                            "tuned" (the best candidate converges in every
#                                            one of its campaign runs; tuning/command.py --
#                                            the paper's hypotheses, (16) included, are
#                                            reported, not required)
#   * reports/claim_audit/counterexamples/counterexample_theorem1_X.toml
#                                         <- counterexamples/cex_1.toml, when one was found
#                                            and confirmed by fsmc verify
# The script never deletes or overwrites anything under examples/: the committed,
# hand-checked examples/tuned_*.toml and examples/counterexample_theorem1_*.toml are
# promoted from these outputs by hand (after reading them), never by this script.
# Stale outputs of earlier runs under reports/claim_audit/ are removed. `python reports/claim_audit_table.py`
# prints the README tables from reports/claim_audit/*/claim_audit.json.
# Budgets: BUDGET_NUM (default 1000) for the numerical example, BUDGET_ARM (default
# 300) for the arm; SEED (default 0).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -x .venv/bin/fsmc ] && ! command -v fsmc >/dev/null 2>&1; then
    PATH="$PWD/.venv/bin:$PATH"
fi
BUDGET_NUM=${BUDGET_NUM:-1000}
BUDGET_ARM=${BUDGET_ARM:-300}
SEED=${SEED:-0}
root=reports/claim_audit
mkdir -p "$root/designs" "$root/tuned" "$root/counterexamples"

# variant SRC NAME OLD NEW: copy examples/SRC.toml with the plant options OLD -> NEW
variant() {
    local src="examples/$1.toml" dst="$root/designs/$2.toml"
    # the first `name = ...` line is the design's name (the plant's comes later)
    sed -e "s/^options = { $3 }/options = { $4 }/" -e "0,/^name = \"$1\"/s//name = \"$2\"/" \
        -e "s/^description = \"\(.*\)\"$/description = \"\1 [claim-audit variant $2]\"/" \
        "$src" > "$dst.tmp"
    if ! grep -q "^options = { $4 }" "$dst.tmp" || ! grep -q "^name = \"$2\"" "$dst.tmp"; then
        echo "claim_audit.sh: cannot derive $2 from $src" >&2
        rm -f "$dst.tmp"
        exit 2
    fi
    mv "$dst.tmp" "$dst"
}
variant paper_numerical paper_numerical 'root = "cbrt"' 'root = "cbrt"'
variant paper_numerical paper_numerical_cube 'root = "cbrt"' 'root = "cube"'
for s in step sine; do
    for disc in paper euler rk4; do
        variant "paper_arm_$s" "paper_arm_${s}_$disc" 'discretization = "paper"' \
            "discretization = \"$disc\""
    done
done

status=0
for design in "$root"/designs/*.toml; do
    name=$(basename "$design" .toml)
    case "$name" in paper_numerical*) budget=$BUDGET_NUM ;; *) budget=$BUDGET_ARM ;; esac
    tmp="$root/.$name.tmp"
    rm -rf "$tmp"
    start=$(date +%s.%N)
    set +e
    fsmc tune "$design" --out "$tmp" --budget "$budget" --seed "$SEED" > "$tmp.log" 2>&1
    rc=$?
    set -e
    secs=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
    if [ "$rc" -gt 1 ] || [ ! -f "$tmp/claim_audit.json" ]; then
        echo "claim_audit.sh: fsmc tune failed for $name (exit $rc):" >&2
        cat "$tmp.log" >&2
        status=1
        continue
    fi
    mv "$tmp.log" "$tmp/tune.log"
    rm -f "$tmp/claim_audit.svg" "$tmp/candidates.jsonl.gz"
    gzip -n "$tmp/candidates.jsonl"
    rm -rf "$root/$name"
    mv "$tmp" "$root/$name"
    # only this script's own outputs (never examples/, see the header)
    rm -f "$root/tuned/tuned_$name.toml" "$root/counterexamples/counterexample_theorem1_$name.toml"
    if grep -q '"status": "tuned"' "$root/$name/tune.json"; then
        cp "$root/$name/best.toml" "$root/tuned/tuned_$name.toml"
    fi
    if [ -f "$root/$name/counterexamples/cex_1.toml" ]; then
        cp "$root/$name/counterexamples/cex_1.toml" \
            "$root/counterexamples/counterexample_theorem1_$name.toml"
    fi
    echo "claim_audit.sh: $root/$name written in ${secs} s (fsmc tune exit $rc, budget $budget)"
done
# the readable grid of each audit's outcome maps (claim_audit_grid.png)
python reports/claim_audit_figure.py || status=1
exit "$status"
