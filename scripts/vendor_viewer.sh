#!/usr/bin/env bash
# Rebuild the 3D player's vendored three.js bundle: scenemotion/browse/static/three-viewer.min.js.
#   three    0.187.0  (MIT)  WebGLRenderer, GLTFLoader, OrbitControls, AnimationMixer, …
#   esbuild  0.28.2   (MIT)  bundles them into one classic (IIFE) script that sets `window.SMThree`
# A classic script, not an ES module: Chromium refuses module scripts on file:// pages (CORS, origin
# null), and `scenemotion browse` pages must open from file://. Needs node + npm and the npm registry at
# build time only; nothing is fetched at run time. Same versions → same bytes (sha256 in static/README.md).
set -euo pipefail
THREE_VERSION=0.187.0
ESBUILD_VERSION=0.28.2
repo="$(cd "$(dirname "$0")/.." && pwd)"
static="$repo/scenemotion/browse/static"
work="$(mktemp -d /tmp/scenemotion-vendor.XXXXXX)"
trap 'rm -rf "$work"' EXIT
cd "$work"
npm init -y >/dev/null
npm install --no-audit --no-fund --silent "three@$THREE_VERSION" "esbuild@$ESBUILD_VERSION"
# the names browse.js uses; listing them (not `import *`) lets esbuild drop the rest of three
cat > entry.js <<'JS'
import {
  AmbientLight, AnimationMixer, Box3, Clock, Color, DirectionalLight, DoubleSide, GridHelper, HemisphereLight,
  LoopRepeat, PerspectiveCamera, Plane, Scene, SRGBColorSpace, Vector3, WebGLRenderer,
} from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
window.SMThree = {
  AmbientLight, AnimationMixer, Box3, Clock, Color, DirectionalLight, DoubleSide, GridHelper, HemisphereLight,
  LoopRepeat, PerspectiveCamera, Plane, Scene, SRGBColorSpace, Vector3, WebGLRenderer, GLTFLoader, OrbitControls,
  REVISION: '0.187.0',
};
JS
./node_modules/.bin/esbuild entry.js --bundle --format=iife --minify --legal-comments=eof --target=es2020 \
  --log-level=warning --outfile="$work/three-viewer.min.js"
cp "$work/three-viewer.min.js" "$static/three-viewer.min.js"
cp node_modules/three/LICENSE "$static/LICENSE.three.txt"
sha256sum "$static/three-viewer.min.js"
