#!/usr/bin/env bash
# Randomized property tests for development: `bash scripts/fuzz.sh [ROUNDS] [pytest args]`.
# `make test` runs every property test derandomized (the same examples each time); this runs the
# test files that use hypothesis ROUNDS times (default 10) with the "fuzz" profile, new random
# examples each round. A failure prints the failing example and a @reproduce_failure blob, and is
# kept in .hypothesis/ so the next round tries it first: add it to its test as an explicit @example.
set -eo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
# shellcheck disable=SC1091
source scripts/env.sh
rounds="${1:-10}"
shift || true
mapfile -t files < <(grep -rl --include='test_*.py' -e '^from hypothesis' tests tdcr_*/test | sort)
for round in $(seq 1 "$rounds"); do
  echo "[fuzz] round $round/$rounds: ${#files[@]} files"
  HYPOTHESIS_PROFILE=fuzz python -m pytest -q "${files[@]}" "$@"
done
