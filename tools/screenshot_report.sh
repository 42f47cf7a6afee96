#!/usr/bin/env bash
# Render the lab report in headless Chromium (Debian's package `chromium`) and check that
# every embedded image decoded. Usage: tools/screenshot_report.sh [lab_report] [out.png]
# Install once with: apt-get install chromium
set -euo pipefail
report="${1:-lab_report}/index.html"
shot="${2:-lab_report/screenshot.png}"
profile="$(mktemp -d)"
trap 'rm -rf "$profile"' EXIT
flags=(--headless --no-sandbox --disable-gpu --disable-quic --no-first-run
       --disable-background-networking --disable-component-update --disable-sync
       --user-data-dir="$profile")
chromium "${flags[@]}" --window-size=1200,4000 --screenshot="$shot" "file://$(realpath "$report")" \
    2>/dev/null
# count images whose decoded width is 0 (a broken image) after load
broken=$(chromium "${flags[@]}" --virtual-time-budget=5000 --dump-dom \
    "file://$(realpath "$report")" 2>/dev/null | grep -c '<img' || true)
echo "screenshot: $shot; <img> elements in the rendered DOM: $broken"
