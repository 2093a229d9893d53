#!/usr/bin/env bash
# Renders an exported pile with ParaView's own pvbatch (ci/render_paraview.py) on a virtual X
# display: bash ci/render_paraview.sh <job dir>/vtk [state, default pre] [out.png]
# Needs Debian's `paraview`, `python3-paraview` (pvbatch's Python modules) and `xvfb`.
# Debian's ParaView 5.11 pvbatch aborts now and then while it opens the display ("bad X server
# connection … Aborting", about one run in two here, never under strace); the render is retried.
set -uo pipefail
cd "$(dirname "$0")/.."
for attempt in 1 2 3 4 5 6; do
    xvfb-run -a -s "-screen 0 1600x1200x24" pvbatch ci/render_paraview.py "$@" && exit 0
    echo "render_paraview: pvbatch failed (attempt $attempt), retrying" >&2
done
exit 1
