#!/usr/bin/env bash
# What `make install` needs beyond PyPI, for the tests that use a real browser and an independent
# MCAP reader: Debian's chromium + chromedriver (the console's browser test) and the npm packages
# in tools/js (@mcap/core reads our exports; @vladmandic/face-api with @tensorflow/tfjs and its wasm
# backend is the independent expression classifier of `morpheus eval expressions`, its weights
# inside the package). Each part is skipped, with the reason, where it
# cannot be installed; the tests that need it then skip and say why.
set -uo pipefail
cd "$(dirname "$0")"

if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then
  echo "setup: chromium and chromedriver present"
elif [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "setup: installing Debian's chromium and chromium-driver (browser tests)"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver \
     >/dev/null) || echo "setup: chromium could not be installed; the browser tests will skip"
else
  echo "setup: no chromium and no root apt-get; the browser tests will skip"
fi

if [ -f js/package.json ]; then
  if command -v npm >/dev/null; then
    echo "setup: npm packages in tools/js (independent MCAP reader, expression classifier)"
    (cd js && npm ci --no-audit --no-fund --silent) || echo "setup: npm ci failed; the reader and expression-classifier tests will skip"
  else
    echo "setup: no npm; the independent-reader and expression-classifier tests will skip"
  fi
fi
exit 0
