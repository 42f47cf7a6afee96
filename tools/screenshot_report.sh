#!/usr/bin/env bash
# Render the lab report in headless Chromium (Debian's package `chromium`): take a
# screenshot, print the page to PDF (as "Save as PDF" does, with the print stylesheet),
# and check that every embedded image decoded (the page marks <body> with data-images and
# data-images-decoded once loaded) and that the PDF has at least one page per section
# group (Q1-Q4, Q5-Q9, Q10-Q13, Q14-Q18: each starts a printed page). Exits 1 otherwise.
# Usage: tools/screenshot_report.sh [lab_report] [out.png] [out.pdf]
# Install with: apt-get install chromium
set -euo pipefail
dir="${1:-lab_report}"
page="$(realpath "$dir/index.html")"
report="file://$page"
shot="${2:-$dir/screenshot.png}"
pdf="${3:-$dir/report.pdf}"
profile="$(mktemp -d)"
trap 'rm -rf "$profile"' EXIT
flags=(--headless --no-sandbox --disable-gpu --disable-quic --no-first-run
       --disable-background-networking --disable-component-update --disable-sync
       --user-data-dir="$profile")
chromium "${flags[@]}" --window-size=1200,4000 --screenshot="$shot" "$report" 2>/dev/null
chromium "${flags[@]}" --no-pdf-header-footer --print-to-pdf="$pdf" "$report" 2>/dev/null
body=$(chromium "${flags[@]}" --virtual-time-budget=5000 --dump-dom "$report" 2>/dev/null \
       | grep -o '<body[^>]*>' || true)
images=$(sed -n 's/.*data-images="\([0-9]*\)".*/\1/p' <<<"$body")
decoded=$(sed -n 's/.*data-images-decoded="\([0-9]*\)".*/\1/p' <<<"$body")
groups=$(grep -o '<section id="[^"]*" class="group">' "$page" | wc -l)
pages=$(grep -ao '/Type */Pages*' "$pdf" | grep -vc 'Pages' || true)
echo "screenshot: $shot; images decoded: ${decoded:-?} of ${images:-?}"
echo "pdf: $pdf; $pages pages for $groups section groups"
[[ -n "$images" && "$images" -gt 0 && "$decoded" == "$images" ]]
[[ "$groups" -gt 0 && "$pages" -ge "$groups" ]]
