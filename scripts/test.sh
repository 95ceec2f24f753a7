#!/usr/bin/env bash
# The test command: ruff, then pytest over tests/ and every package's test/ directory.
# Extra arguments go to pytest. Exits non-zero on any failure and when no test ran.
set -eo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
# shellcheck disable=SC1091
source scripts/env.sh
echo "[test] ruff check"
ruff check .
echo "[test] pytest"
set +e
python -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "[test] no tests were collected: failing"
  exit 1
fi
exit "$rc"
