#!/usr/bin/env bash
# Per-ISA batch-1 latency of the CNN next to ONNX Runtime, in one run on this machine:
# every kernel family this CPU supports, the default and the paper-sized network, the
# measured FMA peak, and ONNX Runtime (1 thread, same weights). See bench/benches/isa.rs.
#
# Usage: bench/isa.sh            (creates target/bench-venv with numpy, safetensors, onnx and
#                                 onnxruntime from PyPI the first time; not part of CI)
#        UUV_BENCH_PYTHON=/path/to/python3 bench/isa.sh   (a Python that has them already)
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ -z "${UUV_BENCH_PYTHON:-}" ]]; then
    venv=target/bench-venv
    if ! "$venv/bin/python3" -c "import numpy, safetensors, onnx, onnxruntime" 2>/dev/null; then
        echo "creating $venv (numpy, safetensors, onnx, onnxruntime)" >&2
        python3 -m venv "$venv"
        "$venv/bin/pip" install --quiet numpy safetensors onnx onnxruntime
    fi
    export UUV_BENCH_PYTHON="$PWD/$venv/bin/python3"
fi
exec cargo bench -p uuv-bench --bench isa
