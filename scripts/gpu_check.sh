#!/usr/bin/env bash
# On a GPU machine with a CUDA torch already installed (no network needed): build the extension
# with its CUDA kernels in place, run the whole test suite, then the benchmarks. Results go to
# ${OUT:-benchmarks/results}. Extra site-packages (e.g. nuscenes-devkit unpacked offline) can be
# put on PYTHONPATH beforehand. PYTEST_K selects tests (pytest -k), PYTEST_ARGS adds pytest options,
# BENCHMARKS lists the benchmark scripts (default: the ones that time the device; the CPU
# oversubscription and the multi-GPU scaling benchmarks take other arguments), BENCH_TIMEOUT caps
# each (seconds).
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-benchmarks/results}
mkdir -p "$out"
python=${PYTHON:-python3}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"  # the in-place build
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
POLARSTREAM_CUDA=1 MAX_JOBS=${MAX_JOBS:-16} "$python" setup.py -q build_ext --inplace 2>&1 | tail -20
"$python" -m pytest tests -q -p no:cacheprovider ${PYTEST_K:+-k "$PYTEST_K"} ${PYTEST_ARGS:-} 2>&1 | tee "$out/pytest.txt" | tail -40
device_benchmarks="benchmarks/bench_scatter.py benchmarks/bench_context_pad.py
  benchmarks/bench_range_norm.py benchmarks/bench_nms.py benchmarks/bench_model.py
  benchmarks/bench_canvas_memory.py"
for bench in ${BENCHMARKS:-$device_benchmarks}; do
  timeout "${BENCH_TIMEOUT:-600}" "$python" "$bench" --device cuda 2>&1 \
    | tee "$out/$(basename "$bench" .py).txt" | tail -30
done
cp benchmarks/results/*.json "$out/" 2>/dev/null || true
