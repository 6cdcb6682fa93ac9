#!/usr/bin/env bash
# Regenerate requirements/lock-pyX.Y.txt for the python3 on PATH from requirements.in:
# the exact set pip resolves and would install (pip's --report), not a `pip freeze`, which
# would list the ROS wheels' egg-info names (rclpy==7.1.5, ...) that are not PyPI packages.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
py=${PYTHON:-python3}
ver=$("$py" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$py" -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install -q --dry-run --ignore-installed --report "$tmp/report.json" \
    -r "$root/requirements/requirements.in" 2>"$tmp/pip.log" || { cat "$tmp/pip.log" >&2; exit 1; }
"$tmp/venv/bin/python" - "$tmp/report.json" "$root/requirements/lock-py$ver.txt" <<'PY'
import json
import sys

report = json.load(open(sys.argv[1]))
rows = sorted((x['metadata']['name'], x['metadata']['version']) for x in report['install'])
with open(sys.argv[2], 'w') as f:
    f.write('# Lock of what pip installs from requirements.in on this CPython version,\n')
    f.write('# made by: scripts/make_lock.sh (pip install --dry-run --report), not pip freeze.\n')
    f.writelines(f'{name}=={version}\n' for name, version in rows)
print(f'{sys.argv[2]}: {len(rows)} packages')
PY
