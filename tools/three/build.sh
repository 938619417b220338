#!/usr/bin/env bash
# Rebuilds the vendored three.js of report.html's 3D view from npm (three and esbuild at the
# versions pinned in package.json / package-lock.json):
#   bash tools/three/build.sh
# writes assets/three/three.report.min.js (compiled into uvtrack with include_bytes!) and
# assets/three/LICENSE. Record a version change in assets/three/README.md.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="$here/../../assets/three"
cd "$here"
npm ci --silent --no-audit --no-fund
version=$(node -p "JSON.parse(require('fs').readFileSync('node_modules/three/package.json')).version")
{
  printf '/* three.js %s (https://threejs.org). Copyright 2010-2026 three.js authors. MIT licence: full text in LICENSE (assets/three) or three.LICENSE (beside a report). Bundled for uvtrack by tools/three/build.sh. */\n' "$version"
  npx --no-install esbuild entry.js --bundle --minify --format=iife --global-name=THREE \
    --legal-comments=none --target=es2020 --log-level=warning
} > "$out/three.report.min.js.tmp"
mv "$out/three.report.min.js.tmp" "$out/three.report.min.js"
cp node_modules/three/LICENSE "$out/LICENSE"
echo "three $version -> $out/three.report.min.js ($(wc -c < "$out/three.report.min.js") bytes)"
