#!/usr/bin/env bash
# A tour of the mtiso command line on built-in phantoms (no data needed).
# Usage: examples/cli_tour.sh [OUTPUT_FOLDER]   (default: a new temporary folder)
set -euo pipefail
out="${1:-$(mktemp -d)}"
mkdir -p "$out"
cd "$out"

mtiso schemes
mtiso info phantom:torus:major=10,minor=4

# The README's main command: a sphere mesh and its accuracy report (analytic truth beside it)
mtiso extract phantom:sphere:radius=10 -o sphere.ply --report sphere.json --force

# Scheme and auxiliary points, world space and format
mtiso extract phantom:ellipsoid:radii=12x9x6,spacing=0.8 -s 24 --aux cubic --space lps \
    -o ellipsoid.obj --force

# A raw file: write one with numpy, then read it back with its geometry
python - <<'PY'
import mtiso
mtiso.load("phantom:sphere:radius=6,spacing=0.5").data.astype("<f4").tofile("sphere.raw")
PY
shape=$(mtiso info phantom:sphere:radius=6,spacing=0.5 --json |
        python -c "import json, sys; print('x'.join(map(str, json.load(sys.stdin)['shape'])))")
mtiso extract sphere.raw --shape "$shape" --dtype float32 --spacing 0.5 -l 0 \
    --smooth 5 --decimate 0.5 -o sphere_raw.stl --force

# Several inputs at once with a file name template
mtiso extract phantom:sphere:radius=5 phantom:torus -o '{stem}_{scheme}.ply' --force -q

# Errors are one line on stderr with a documented exit code (here 5: output exists)
mtiso extract phantom:sphere -o sphere.ply || echo "exit code $?"
ls -l "$out"
