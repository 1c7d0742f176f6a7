#!/usr/bin/env bash
# GPU readiness: on a machine with an NVIDIA GPU and no network, find the GPU's OpenCL
# platform; print the compiler's register and spill report for the hot programs; time the
# lattice lanes (CLSWAY_LATTICE_LANES 1, the GPU's default, against 8, the CPU's) at 10 trees;
# run the benchmark up to the paper's 200 trees and then the test suite on it; one summary.
#
#     bash bench/gpu.sh [--trees 1,10,50,200]
#
# Needs the project installed (make setup, or .venv carried over). pyopencl's wheel brings its
# own ICD loader, which reads OCL_ICD_VENDORS: when /etc/OpenCL/vendors has no NVIDIA entry,
# this script writes one into a temporary folder pointing at libnvidia-opencl.so.1.
set -uo pipefail
cd "$(dirname "$0")/.."
TREES="1,10,50,200"
[ "${1:-}" = "--trees" ] && TREES="$2"
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python3
export POCL_CACHE_DIR="${POCL_CACHE_DIR:-$PWD/.cache/pocl}"
OUT="${OUT:-$PWD/out/gpu}"
mkdir -p "$OUT"

if ! ls /etc/OpenCL/vendors/*nvidia* >/dev/null 2>&1; then
  lib=$(ldconfig -p 2>/dev/null | awk '/libnvidia-opencl\.so\.1/{print $NF; exit}')
  [ -z "$lib" ] && lib=$(ls /usr/lib/x86_64-linux-gnu/libnvidia-opencl.so.1 /usr/lib64/libnvidia-opencl.so.1 /usr/local/nvidia/lib64/libnvidia-opencl.so.1 2>/dev/null | head -1)
  if [ -n "$lib" ]; then
    vendors=$(mktemp -d)
    echo "$lib" > "$vendors/nvidia.icd"
    ls /etc/OpenCL/vendors/*.icd >/dev/null 2>&1 && cp /etc/OpenCL/vendors/*.icd "$vendors/" 2>/dev/null
    export OCL_ICD_VENDORS="$vendors"
    echo "gpu.sh: NVIDIA ICD at $lib (OCL_ICD_VENDORS=$vendors)"
  else
    echo "gpu.sh: no libnvidia-opencl.so.1 found; listing what OpenCL sees"
  fi
fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null | sed 's/^/gpu.sh: /'
"$PY" -m clsway devices | tee "$OUT/devices.txt"
if ! grep -qi nvidia "$OUT/devices.txt"; then
  echo "gpu.sh: no NVIDIA OpenCL device visible; stopping"; exit 1
fi
export CLSWAY_DEVICE=nvidia

# Registers and spills a work-item (NVIDIA's -cl-nv-verbose: ptxas' lines in the build log).
"$PY" - > "$OUT/registers.txt" 2>&1 <<'PYEOF'
import pyopencl as cl
from clsway.kernel_source import program_source
from clsway.runtime import build_options, default_lattice_lanes, program_options, select_device
device = select_device()
lanes = default_lattice_lanes(device)
ctx = cl.Context([device])
for stage in ("lattice", "collide", "leaves", "noise", "branches"):
    options = [*program_options(device, lanes), "-cl-nv-verbose"]
    program = cl.Program(ctx, program_source(stage)).build(options=options)
    log = program.get_build_info(device, cl.program_build_info.LOG)
    print(f"== {stage} ({' '.join(build_options(device))}, LATTICE_LANES={lanes})")
    print("\n".join(line for line in log.splitlines() if "registers" in line or "spill" in line or "Compiling" in line))
PYEOF
grep -c registers "$OUT/registers.txt" | sed 's/^/gpu.sh: register lines: /'
for lanes in 1 8; do
  CLSWAY_LATTICE_LANES=$lanes "$PY" -m clsway bench --trees 10 --steps 8 --no-numpy --json > "$OUT/bench_lanes$lanes.json" 2>> "$OUT/bench.err"
done
"$PY" -m clsway bench --trees "$TREES" --steps 8 --json > "$OUT/bench.json" 2>> "$OUT/bench.err"; bench_rc=$?
start=$(date +%s)
"$PY" -m pytest -q -p no:cacheprovider -x > "$OUT/tests.txt" 2>&1; tests_rc=$?
tests_s=$(( $(date +%s) - start ))
tail -3 "$OUT/tests.txt"

"$PY" - "$OUT" "$tests_rc" "$tests_s" "$bench_rc" <<'PYEOF'
import json, sys
from pathlib import Path
out, tests_rc, tests_s, bench_rc = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3], int(sys.argv[4])
tail = (out / "tests.txt").read_text().strip().splitlines()[-1:] or ["(no output)"]
print(f"\n== summary ==\ntests: rc {tests_rc} in {tests_s} s: {tail[0]}")
if bench_rc != 0:
    print(f"bench: rc {bench_rc}\n" + (out / "bench.err").read_text()[-2000:])
    sys.exit(1)
from clsway.bench import format_table
print(format_table(json.loads((out / "bench.json").read_text())))
for lanes in (1, 8):
    f = out / f"bench_lanes{lanes}.json"
    if f.exists():
        print(f"\nLATTICE_LANES={lanes}, 10 trees:\n" + format_table(json.loads(f.read_text())))
PYEOF
