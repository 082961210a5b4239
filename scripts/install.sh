#!/usr/bin/env bash
# Creates .venv, installs polarstream's dependencies and builds the native extension in place.
#   TORCH_SPEC   torch requirement to install when the venv has none (default torch==2.13.0, the
#                CPU build; on a GPU machine pass e.g. TORCH_SPEC=torch==2.11.0 or reuse an
#                installed CUDA torch with USE_SYSTEM_SITE_PACKAGES=1)
#   POLARSTREAM_CUDA  1 / 0 / auto (default): build the CUDA kernels
#   MAX_JOBS     parallel compile jobs (default: all cores)
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  if [ "${USE_SYSTEM_SITE_PACKAGES:-0}" = 1 ]; then
    "$python" -m venv --system-site-packages .venv
  else
    "$python" -m venv .venv
  fi
fi
pip=(.venv/bin/python -m pip install -q --disable-pip-version-check)
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  "${pip[@]}" "${TORCH_SPEC:-torch==2.13.0}"
fi
"${pip[@]}" -r requirements.txt
MAX_JOBS=${MAX_JOBS:-$(nproc)} "${pip[@]}" --no-build-isolation -e .
.venv/bin/python -c "import polarstream.ops as o; print('polarstream built; CUDA kernels:', o.cuda_kernels_built())"
