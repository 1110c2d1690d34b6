#!/usr/bin/env bash
# Chromium and its WebDriver for the browser tests: nothing to do when both are on PATH; else, as root,
# Debian's packages (chromium, chromium-driver) or Ubuntu's (chromium-browser, chromium-chromedriver),
# after an 'apt-get update' when the package lists are stale. Exits 1 with one line when it cannot.
set -u
have() { { command -v chromium || command -v chromium-browser; } >/dev/null && command -v chromedriver >/dev/null; }
have && exit 0
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
  echo "install_chromium: no Chromium + chromedriver on PATH and no root apt-get here: install them (Debian: chromium chromium-driver; Ubuntu: chromium-browser chromium-chromedriver)" >&2
  exit 1
fi
try() { apt-get install -y -qq "$@" >/dev/null 2>&1 && have; }
for attempt in 1 2; do
  try chromium chromium-driver && exit 0
  try chromium-browser chromium-chromedriver && exit 0
  [ "$attempt" = 1 ] && apt-get update -qq >/dev/null 2>&1
done
echo "install_chromium: apt-get could not install Chromium and its driver (Debian: chromium chromium-driver; Ubuntu: chromium-browser chromium-chromedriver)" >&2
exit 1
