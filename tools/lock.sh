#!/usr/bin/env bash
# Regenerate requirements.lock (exact versions of every dependency, transitive ones included, with the
# test, dashboard and lint extras) from pyproject.toml, with pip-compile (pip-tools) in a throwaway venv, for the Python 3.11
# and the platform (Linux x86_64) this runs on. Existing pins are kept unless --upgrade (all packages) or
# --upgrade-package NAME is given; any other pip-compile option is passed on. See docs/environment.md.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' \
    || { echo "tools/lock.sh: the lock is for Python 3.11; python3 is $(python3 -V)" >&2; exit 1; }
venv=$(mktemp -d)
trap 'rm -rf "$venv"' EXIT
python3 -m venv "$venv"
"$venv/bin/pip" install -q "pip-tools>=7.4,<8"
# --strip-extras: pip refuses extras in a constraints file; no index or find-links lines (they are the
# machine's, not the project's)
CUSTOM_COMPILE_COMMAND="tools/lock.sh" "$venv/bin/pip-compile" -q --extra test --extra dashboard --extra lint --strip-extras \
    --no-emit-index-url --no-emit-find-links --no-emit-trusted-host -o requirements.lock "$@" pyproject.toml
echo "requirements.lock: $(grep -c '==' requirements.lock) packages pinned"
