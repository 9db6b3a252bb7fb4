#!/usr/bin/env bash
# Install the Debian packages scenemotion needs, only those missing (a second run installs nothing).
#   libusb-1.0-0           open3d will not import without it
#   sweethome3d-furniture  real furniture models for `make-room` (rooms fall back to primitives without)
#   assimp-testmodels      CMU mocap BVH clips for the motion corpus
#   blender python3-numpy  the tests import motion.glb into Blender headless (its glTF add-on needs numpy)
#   chromium               the tests open the dataset browser page in a real browser (Playwright)
#   postgresql             the tests and benchmarks/collection_scale.py run Prefect on a real PostgreSQL 15
set -euo pipefail
packages=(libusb-1.0-0 sweethome3d-furniture assimp-testmodels blender python3-numpy chromium postgresql)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null; then
  echo "warning: not a Debian system; install the equivalents of: ${missing[*]}" >&2
  exit 0
fi
sudo=""
[ "$(id -u)" -ne 0 ] && sudo="sudo"
echo "installing Debian packages: ${missing[*]}" >&2
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
