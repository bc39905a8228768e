#!/usr/bin/env bash
# Creates .venv with Python 3.10 and the pinned stack; skips all work when up to date.
#
# The heavy dependencies (TensorFlow, Reverb, Launchpad, MuJoCo: about 2 GiB) live in
# a cache keyed on the hash of setup.py and constraints.txt, built once per machine
# under ${OHS_CACHE_DIR:-~/.cache/ohs}. Each checkout's .venv is a small venv that
# points at that cache and holds the project itself, installed editable.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python310() {
  if command -v python3.10 >/dev/null 2>&1 && python3.10 -c 'import sys' >/dev/null 2>&1; then
    command -v python3.10; return
  fi
  if command -v pyenv >/dev/null 2>&1; then
    local root; root=$(pyenv root)
    for p in "$root"/versions/3.10.*/bin/python3.10; do
      if [[ -x $p ]]; then echo "$p"; return; fi
    done
  fi
  echo "bootstrap: Python 3.10 was not found; install it (for example 'pyenv install 3.10.13' or 'apt-get install python3.10') and run this again." >&2
  exit 1
}

hash=$(cat setup.py constraints.txt | sha256sum | cut -c1-16)
stamp=.venv/.ohs-stamp
if [[ -f $stamp && $(cat "$stamp") == "$hash" ]]; then
  exit 0
fi

py=$(find_python310)
# The project's requirements (not the project itself) under the pins.
requirements=$("$py" - <<'PY'
import ast, pathlib
tree = ast.parse(pathlib.Path('setup.py').read_text())
reqs = []
for node in ast.walk(tree):
  if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') in (
      'INSTALL_REQUIRES', 'TEST_REQUIRES'):
    reqs += ast.literal_eval(node.value)
print('\n'.join(reqs))
PY
)
# The stack's cache is keyed on what it holds (the requirements and their
# pins), so a new console script in setup.py does not reinstall it.
deps_hash=$( (echo "$requirements"; cat constraints.txt) | sha256sum | cut -c1-16)
cache=${OHS_CACHE_DIR:-$HOME/.cache/ohs}
deps=$cache/deps-$deps_hash
if [[ ! -f $deps/.complete ]]; then
  echo "bootstrap: installing the pinned stack into $deps (a few minutes, about 2 GiB, once per machine)"
  start=$(date +%s)
  rm -rf "$deps.partial"
  mkdir -p "$cache"
  "$py" -m venv "$deps.partial"
  "$deps.partial/bin/pip" install -qq --upgrade 'pip==23.3.2' 'setuptools==69.0.3' wheel
  echo "$requirements" > "$deps.partial/requirements.txt"
  "$deps.partial/bin/pip" install -qq -r "$deps.partial/requirements.txt" -c constraints.txt
  touch "$deps.partial/.complete"
  rm -rf "$deps"
  mv "$deps.partial" "$deps"
  echo "bootstrap: stack installed in $(( $(date +%s) - start )) s"
fi

rm -rf .venv
"$py" -m venv .venv
site=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
deps_site=$("$deps/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
# A .pth line that starts with 'import' runs: addsitedir also processes the cache's own
# .pth files, so the cached packages behave as if installed here.
echo "import site; site.addsitedir('$deps_site')" > "$site/ohs-deps.pth"
.venv/bin/pip install -qq --disable-pip-version-check --no-deps --no-build-isolation -e . 
echo "$hash" > "$stamp"
echo "bootstrap: .venv ready"
