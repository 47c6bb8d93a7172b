#!/usr/bin/env bash
# Lint (ruff) and run every test (pytest) with the workspace's .venv; extra args go to pytest.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

# Keep ROS traffic on this machine and away from other test runs (domain ids 1..100).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(($$ % 100 + 1))}"
export MPLBACKEND="${MPLBACKEND:-Agg}"

.venv/bin/ruff check src tests
# Two workers (pytest-xdist), each taking whole modules (their fixtures run once): each
# worker gets its own block of ROS domains (flex_msgs_util.testing). `-n 0` runs serially.
exec .venv/bin/python -m pytest -q -n 2 --dist loadscope "$@"
