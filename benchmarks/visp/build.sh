#!/bin/sh
# Builds track_edges next to this script from Debian's libvisp-dev (apt-get install libvisp-dev):
#   benchmarks/visp/build.sh [OUTPUT]
# Prints why and exits 1 when ViSP is not installed, so the benchmark can leave its column out.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-"$here/track_edges"}
if ! pkg-config --exists visp; then
    echo "ViSP is not installed (pkg-config finds no visp.pc): apt-get install libvisp-dev" >&2
    exit 1
fi
# shellcheck disable=SC2046  # pkg-config's flags are meant to split
exec ${CXX:-g++} -O2 -o "$out" "$here/track_edges.cpp" $(pkg-config --cflags --libs visp)
