#!/usr/bin/env bash
# Render the lab report in headless Chromium (Debian's package `chromium`), take a
# screenshot, and check that every embedded image decoded (the page marks <body> with
# data-images and data-images-decoded once loaded). Exits 1 if any image did not decode.
# Usage: tools/screenshot_report.sh [lab_report] [out.png]; install with: apt-get install chromium
set -euo pipefail
report="file://$(realpath "${1:-lab_report}/index.html")"
shot="${2:-${1:-lab_report}/screenshot.png}"
profile="$(mktemp -d)"
trap 'rm -rf "$profile"' EXIT
flags=(--headless --no-sandbox --disable-gpu --disable-quic --no-first-run
       --disable-background-networking --disable-component-update --disable-sync
       --user-data-dir="$profile")
chromium "${flags[@]}" --window-size=1200,4000 --screenshot="$shot" "$report" 2>/dev/null
body=$(chromium "${flags[@]}" --virtual-time-budget=5000 --dump-dom "$report" 2>/dev/null \
       | grep -o '<body[^>]*>' || true)
images=$(sed -n 's/.*data-images="\([0-9]*\)".*/\1/p' <<<"$body")
decoded=$(sed -n 's/.*data-images-decoded="\([0-9]*\)".*/\1/p' <<<"$body")
echo "screenshot: $shot; images decoded: ${decoded:-?} of ${images:-?}"
[[ -n "$images" && "$images" -gt 0 && "$decoded" == "$images" ]]
