#!/usr/bin/env bash
# Installs what the tests need beyond Python packages: Debian's headless Chromium for
# the report's browser test. Returns at once when it is already there.
set -euo pipefail
if command -v chromium >/dev/null 2>&1; then exit 0; fi
if [[ $(id -u) != 0 ]] || ! command -v apt-get >/dev/null 2>&1; then
  echo "install_test_tools: chromium is missing; install Debian's 'chromium' package (apt-get install chromium) and run this again." >&2
  exit 1
fi
echo "install_test_tools: installing Debian's chromium for the report's browser test"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null
apt-get install -y -qq --no-install-recommends chromium >/dev/null
