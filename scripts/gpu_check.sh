#!/usr/bin/env bash
# The GPU record of the tree, run once on a GPU machine with a CUDA torch installed (no network
# needed; extra site-packages such as an unpacked nuscenes-devkit can be put on PYTHONPATH first):
#   1. build the extension with its CUDA kernels in place;
#   2. the tests (TESTS=gpu, the default: the test files that touch the GPU, the rest being
#      CPU-only; TESTS=all: the whole suite; TESTS=none) and, beside them on the same GPU (both
#      check correctness only), compute-sanitizer over the CUDA tests of SANITIZER_TESTS
#      (default tests/ops/test_kernel_coverage.py: every native kernel once on small inputs;
#      the whole of tests/ops took over 330 s a tool on an H200 and covered a fifth of it) but
#      those of torch.compile, opcheck and CUDA graphs (a capture needs torch's caching
#      allocator, which the sanitizer runs turn off) and gradcheck (SANITIZERS, default
#      "memcheck racecheck initcheck"; empty: none), and initcheck over torch.aminmax alone
#      (a control: the canvas
#      ops' coordinate check calls it). The tests stop after TEST_TIMEOUT seconds (default
#      600), the sanitizers after SANITIZER_TIMEOUT (default 1200), by an interrupt, so pytest
#      still lists failures;
#   3. the benchmarks, one at a time on the then idle GPU (BENCHMARKS, empty: none; default all
#      of: scatter context_pad range_norm nms canvas_memory model sector_step profile
#      sector_step_cudnn train_profile sector_host parity cpp_stream band_conv readout;
#      context_pad contiguous and channels_last, band_conv bf16 channels_last,
#      sector_step at n = 32, 4 and 1, profile at n = 4 and 32, both and sector_step_cudnn
#      with the shipped weights (polarstream/weights/polarstream_paper_n4.pt; model and
#      sector_host time random ones), train_profile without and with cuDNN's benchmark mode,
#      parity the bf16 static mode of the shipped weights against float32 on the synthetic
#      validation split,
#      cpp_stream the C++ program of docs/deployment.md against the Python runtime at n = 4 in
#      fp32 and bf16, its CMake build with the CUDA kernels made in build/cmake-cuda while the
#      tests run), each capped at BENCH_TIMEOUT seconds (default 240; cpp_stream twice that);
#   4. benchmarks/results_markdown.py over the JSON results.
# Everything goes to OUT (default benchmarks/results/gpu-record): phases.txt (one line per phase
# with its time and exit status), gpu.txt, build.log, cmake.log, cmake_build.log, pytest.txt,
# <sanitizer>.txt, <bench>.txt, json/<bench>_*.json, parity/parity.json and results.md. The
# training-step profile reads TRAIN_DATA (default: a small synthetic set made in OUT/synthetic
# while the tests run), the parity PARITY_DATA (default: the synthetic train preset made in
# OUT/synthetic-train, as the shipped model's record used). DRY_RUN=1 prints the commands instead
# of running them. Usage:
#   bash scripts/gpu_check.sh
#   TESTS=all SANITIZERS= BENCHMARKS="scatter nms" bash scripts/gpu_check.sh
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-benchmarks/results/gpu-record}
python=${PYTHON:-python3}
tests=${TESTS:-gpu}
sanitizers=${SANITIZERS-memcheck racecheck initcheck}
benchmarks=${BENCHMARKS-scatter context_pad range_norm nms canvas_memory model sector_step
  profile sector_step_cudnn train_profile sector_host parity cpp_stream band_conv readout}
cuda_arch=${TORCH_CUDA_ARCH_LIST:-9.0}
limit=${BENCH_TIMEOUT:-240}
sanitizer_limit=${SANITIZER_TIMEOUT:-1200}
sanitizer_tests=${SANITIZER_TESTS:-tests/ops/test_kernel_coverage.py}
# torch.aminmax over [400000, 3] int32 rows, as the canvas ops' coordinate check makes it
aminmax_control="import torch; x = torch.randint(0, 9, (400000, 3), dtype=torch.int32, device='cuda'); \
print(torch.aminmax(x, dim=0))"
shipped=../polarstream/weights/polarstream_paper_n4.pt  # the shipped weights, from benchmarks/
train_data=${TRAIN_DATA:-$out/synthetic}
parity_data=${PARITY_DATA:-$out/synthetic-train}
mkdir -p "$out/json"
out=$(cd "$out" && pwd)
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1  # the in-place build

phase() { echo "=== $(date -u +%T) $*" | tee -a "$out/phases.txt"; }
run() {  # run LOG COMMAND...: the command (or, with DRY_RUN, its line) with its output in LOG
  local log=$1; shift
  if [ -n "${DRY_RUN:-}" ]; then echo "$*"; return 0; fi
  "$@" > "$log" 2>&1
}
cpp_build() {  # the C++ program and the ops library with their CUDA kernels, in build/cmake-cuda
  run "$out/cmake.log" cmake -S . -B build/cmake-cuda -DPOLARSTREAM_WITH_CUDA=ON \
    -DCMAKE_BUILD_TYPE=Release -DCMAKE_UNITY_BUILD=ON -DCMAKE_CUDA_ARCHITECTURES="${cuda_arch//./}" \
    -DCMAKE_CUDA_COMPILER="$(command -v nvcc || echo "${CUDA_HOME:-/usr/local/cuda}/bin/nvcc")" \
    -DCMAKE_PREFIX_PATH="$("$python" -c 'import torch; print(torch.utils.cmake_prefix_path)')" &&
  run "$out/cmake_build.log" cmake --build build/cmake-cuda -j "${MAX_JOBS:-16}" \
    --target polarstream_stream_sectors
  phase "cpp build rc=$?"
}
keep() {  # the JSON files the benchmark NAME wrote, moved to OUT/json/NAME_*
  [ -n "${DRY_RUN:-}" ] && return 0
  for f in benchmarks/results/*.json; do [ -f "$f" ] && mv "$f" "$out/json/$1_$(basename "$f")"; done
}
bench() {  # bench NAME SCRIPT ARGS...: one benchmark, capped, in benchmarks/ (its imports)
  local name=$1 script=$2; shift 2
  (cd benchmarks && run "$out/$name.txt" timeout "$limit" "$python" "$script" "$@")
  phase "$name rc=$?"
  keep "$name"
}

: > "$out/phases.txt"
phase start
if [ -z "${DRY_RUN:-}" ]; then
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$out/gpu.txt"
  "$python" -c "import sys, torch; print(sys.version.split()[0], torch.__version__, torch.version.cuda)" >> "$out/gpu.txt"
  git log -1 --format=%h >> "$out/gpu.txt" 2>/dev/null
fi
phase build
run "$out/build.log" env POLARSTREAM_CUDA=1 MAX_JOBS="${MAX_JOBS:-16}" \
  TORCH_CUDA_ARCH_LIST="$cuda_arch" "$python" setup.py -q build_ext --inplace
phase "build rc=$?"

phase tests
case $tests in
  gpu) files=$(grep -rlE "DEVICES|requires_cuda|\.cuda|\"cuda\"|'cuda'" tests --include='test_*.py' | sort) ;;
  all) files=tests ;;
  none) files= ;;
  *) echo "TESTS must be gpu, all or none, got '$tests'" >&2; exit 2 ;;
esac
if [ -n "$files" ]; then
  (run "$out/pytest.txt" timeout -s INT -k 60 "${TEST_TIMEOUT:-600}" "$python" -m pytest $files -q \
     -p no:cacheprovider -n "${TEST_WORKERS:-12}" -rfE --durations=15
   phase "pytest rc=$? $(tail -1 "$out/pytest.txt" 2>/dev/null)") &
fi
sanitizer=$(command -v compute-sanitizer || ls /usr/local/cuda*/bin/compute-sanitizer 2>/dev/null | head -1)
if [ -n "$sanitizers" ] && [ -z "$sanitizer" ]; then
  phase "no compute-sanitizer found: $sanitizers skipped"
  sanitizers=
fi
for tool in $sanitizers; do
  (run "$out/$tool.txt" env PYTORCH_NO_CUDA_MEMORY_CACHING=1 timeout -s INT -k 60 "$sanitizer_limit" \
     "$sanitizer" --tool "$tool" --error-exitcode 99 "$python" -m pytest -v -rfE --tb=short \
     -p no:cacheprovider $sanitizer_tests -k "cuda and not compile and not opcheck and not graph and not gradcheck"
   phase "$tool rc=$? $(grep -E 'ERROR SUMMARY' "$out/$tool.txt" 2>/dev/null | tail -1)") &
done
if [[ " $sanitizers " == *" initcheck "* ]]; then  # torch's own reduction, for attributing reports
  (run "$out/initcheck_control.txt" "$sanitizer" --tool initcheck "$python" -c "$aminmax_control"
   phase "initcheck control rc=$? $(grep -E 'ERROR SUMMARY' "$out/initcheck_control.txt" 2>/dev/null)") &
fi
if [[ " $benchmarks " == *" train_profile "* && -z "${TRAIN_DATA:-}" && ! -d "$train_data" ]]; then
  run "$out/synth.log" "$python" -m polarstream synth --dataroot "$train_data" --size small \
    --train-scenes 4 --val-scenes 0 --keyframes 16 --seed 0 --workers 4 &
fi
if [[ " $benchmarks " == *" parity "* && -z "${PARITY_DATA:-}" && ! -d "$parity_data" ]]; then
  run "$out/synth_parity.log" "$python" -m polarstream synth --dataroot "$parity_data" \
    --size train --seed 0 --workers 4 &
fi
if [[ " $benchmarks " == *" cpp_stream "* ]]; then
  cpp_build &
fi
wait
# A test process a timeout left behind (under compute-sanitizer) would share the GPU with the
# benchmarks: those of this session with this script's pytest arguments.
if [ -z "${DRY_RUN:-}" ] && pkill -9 -s 0 -f -- "-m pytest .*-p no:cacheprovider"; then
  phase "killed the test processes the timeouts left"
fi
phase tests-done

for name in $benchmarks; do
  case $name in
    scatter|range_norm|nms|canvas_memory) bench "$name" "bench_$name.py" --device cuda ;;
    context_pad)  # both layouts: the static step's buffers are channels_last
      bench context_pad bench_context_pad.py --device cuda
      bench context_pad_cl bench_context_pad.py --device cuda --channels-last ;;
    model)  # fewer sweeps than the default: every n within the cap
      bench model bench_model.py --device cuda --sweeps 10 --plain-sweeps 5 \
        --json "$out/json/model.json" ;;
    band_conv) bench band_conv bench_band_conv.py --device cuda --channels-last ;;
    readout) bench readout bench_readout.py --device cuda ;;
    sector_step)
      for n in 32 4 1; do
        bench "sector_step_n$n" bench_sector_step.py --device cuda --sectors "$n" \
          --checkpoint "$shipped" --json
      done ;;
    sector_step_cudnn)
      bench sector_step_cudnn bench_sector_step.py --device cuda --sectors 4 32 \
        --modes static-bf16 static-fp32 --cudnn-benchmark --checkpoint "$shipped" --json ;;
    profile)
      for n in 4 32; do
        bench "profile_n$n" profile_sector_step.py --device cuda --sectors "$n" --precision bf16 \
          --checkpoint "$shipped" --json
      done ;;
    train_profile)
      for flag in "" --cudnn-benchmark; do
        bench "train_profile${flag:+_cudnn}" profile_train_step.py --dataroot "$train_data" \
          --device cuda --preset paper --sectors 4 --batch-size 8 --steps 10 --warmup 3 \
          --workers 8 --json $flag
      done ;;
    sector_host) bench sector_host bench_sector_host.py --device cuda --json ;;
    parity)
      bench parity ../experiments/precision_parity.py --dataroot "$parity_data" \
        --checkpoint "$shipped" --precision bf16 \
        --max-points 200000 --device cuda --out "$out/parity" ;;
    cpp_stream)
      for precision in fp32 bf16; do  # twice the cap: each run compiles its package first
        limit=$((limit * 2)) bench "cpp_stream_$precision" bench_cpp_stream.py --device cuda \
          --sectors 4 --precision "$precision" \
          --program ../build/cmake-cuda/polarstream_stream_sectors --json
      done ;;
    *) echo "unknown benchmark '$name'" >&2; exit 2 ;;
  esac
done
(cd benchmarks && run "$out/results.md" "$python" results_markdown.py "$out"/json/*.json)
phase done
