#!/bin/sh
# Regenerate the firmware's C codec (c/ipecd.h, c/ipecd.c) from ipecd.dbc, the single source of every
# frame layout. Run it after every change to the DBC and check the result in; tests/test_firmware_c.py
# fails while the checked-in codec differs from a fresh generation.
#
# usage: firmware_proto/generate.sh [OUTPUT_DIR]      (default: firmware_proto/c)
# PYTHON selects the interpreter that has cantools (default: python3).
set -eu
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-"$here/c"}
# No floating point: encoder MCUs often have no FPU, and every signal is an integer with scale 1.
exec "${PYTHON:-python3}" -m cantools generate_c_source \
    --database-name ipecd \
    --no-floating-point-numbers \
    --output-directory "$out" \
    "$here/ipecd.dbc"
