#!/bin/sh
# One run of the Ceres 2.1 peer and of par4's criterion benchmarks of campaign_a, one right
# after the other, so that both see the same machine. Builds nothing: build first with the
# commands of README.md (the peer into target/ceres-peer/, the benches with
# `cargo bench -p par4-identify --no-run`). Run from the workspace root.
set -eu

target=${CARGO_TARGET_DIR:-target}
peer="$target/ceres-peer/campaign_a"
[ -x "$peer" ] || { echo "missing $peer: build it as README.md says" >&2; exit 1; }

# The newest bench executable of each name (cargo names them NAME-HASH, beside NAME-HASH.d).
newest() {
    ls -t "$target"/release/deps/"$1"-* 2>/dev/null | grep -v '\.d$' | head -n 1 | xargs -r realpath
}
identify=$(newest identify)
inverse=$(newest inverse)
[ -n "$identify" ] && [ -n "$inverse" ] || {
    echo "missing the par4-identify bench executables: cargo bench -p par4-identify --no-run" >&2
    exit 1
}

echo "== $(date -u '+%Y-%m-%d %H:%M:%S UTC'), load average: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "== Ceres 2.1 peer ($peer)"
"$peer" --pairs consecutive --linear-solver DENSE_QR --repetitions 1000
"$peer" --pairs consecutive --linear-solver DENSE_NORMAL_CHOLESKY --repetitions 1000
"$peer" --pairs all --linear-solver DENSE_QR --repetitions 100
"$peer" --pairs all --linear-solver DENSE_NORMAL_CHOLESKY --repetitions 100
echo "== par4 ($inverse, $identify)"
# Criterion's reports go where `cargo bench` puts them.
CRITERION_HOME="$(realpath "$target")/criterion"
export CRITERION_HOME
"$inverse" --bench 'identify/campaign_a_two_stage'
"$identify" --bench 'identify/'
echo "== load average at the end: $(cut -d' ' -f1-3 /proc/loadavg)"
