#!/bin/sh
# Builds the example C node (examples/node_c/node.c) into OUT (default: examples/node_c/node).
# -ffp-contract=off: no fused multiply-add, so the node's arithmetic is the Python reference's, bit for bit.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-$here/node}
cc=${CC:-gcc}
command -v "$cc" >/dev/null 2>&1 || { echo "build.sh: no C compiler ($cc) found" >&2; exit 3; }
"$cc" -std=c11 -D_POSIX_C_SOURCE=200809L -O2 -ffp-contract=off -Wall -Wextra -o "$out" "$here/node.c"
echo "built $out"
