#!/usr/bin/env bash
# Rerun every benchmark of the README's performance table, then regenerate that table.
#
#   bash bench/run_all.sh
#
# Each benchmark writes its Markdown (bench/results.md sections, bench/results_startup.md,
# bench/results_tune.md) and its sidecar bench/results_<name>.json (bench/_results.py);
# bench/readme_tables.py then rewrites the table between <!-- perf:begin --> and
# <!-- perf:end --> of README.md from the sidecars. About 12 minutes on 2 cores; run it on a
# quiet machine (the timings are medians, but a loaded machine still slows them).
# Not in the table, run on their own: python bench/bench_certificate.py (its own
# bench/results_certificate.md) and python bench/bench_limits.py (prints only).
set -euo pipefail
cd "$(dirname "$0")/.."
python bench/bench_codegen.py
python bench/bench_embedded.py
python bench/bench_startup.py
python bench/bench_tune.py
python bench/bench_campaign.py
python bench/readme_tables.py
python bench/readme_tables.py --check
