#!/usr/bin/env bash
# Write docker/requirements.lock: every Python package the image installs besides torch (which comes
# from TORCH_INDEX_URL) and FEDORA itself, pinned to the version installed in .venv, where the tests
# ran. pip resolves the image's requirements (Flower without its simulation extra, the project's
# dependencies, torch for its own dependencies) constrained to .venv's `pip freeze`.
# Re-run after changing pyproject.toml's dependencies or docker/.env's versions:  make docker-lock
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
python=${PYTHON:-.venv/bin/python}
[[ -x $python ]] || { echo "$(basename "$0"): $python does not exist: run 'make .venv/.installed-stamp' first" >&2; exit 1; }

env_value() {  # env_value NAME: its value in docker/.env
    local value
    value=$(sed -n "s/^$1=//p" docker/.env)
    [[ -n $value ]] || { echo "$(basename "$0"): docker/.env does not set $1" >&2; exit 1; }
    printf '%s\n' "$value"
}
flwr_version=$(env_value FLWR_VERSION)
torch_version=$(env_value TORCH_VERSION)

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$python" -m pip freeze --exclude-editable >"$work/constraints.txt"
"$python" - >"$work/requirements.txt" <<'PYTHON'
import re, tomllib
for requirement in tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]:
    if not re.match(r"(flwr|torch)\b", requirement):
        print(requirement)
PYTHON
"$python" -m pip install --quiet --dry-run --ignore-installed --report "$work/report.json" \
    -c "$work/constraints.txt" -r "$work/requirements.txt" "flwr==$flwr_version" "torch==$torch_version"
{
    echo "# Made by docker/lock-requirements.sh (make docker-lock) from .venv; do not edit by hand."
    echo "# Installed with --no-deps after torch, so a package missing here fails the image's pip check."
    "$python" - "$work/report.json" <<'PYTHON'
import json, sys
from packaging.utils import canonicalize_name
report = json.load(open(sys.argv[1]))
pins = {canonicalize_name(item["metadata"]["name"]): item["metadata"]["version"] for item in report["install"]}
del pins["torch"]
for name in sorted(pins):
    print(f"{name}=={pins[name]}")
PYTHON
} >docker/requirements.lock.tmp
mv docker/requirements.lock.tmp docker/requirements.lock
echo "wrote docker/requirements.lock ($(grep -vc '^#' docker/requirements.lock) packages)"
