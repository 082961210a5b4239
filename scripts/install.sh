#!/usr/bin/env bash
# Creates .venv, installs polarstream's dependencies and builds the native extension in place.
#   TORCH_SPEC   torch requirement to install when the venv has none (default torch==2.13.0, the
#                CPU build; on a GPU machine pass e.g. TORCH_SPEC=torch==2.11.0 or reuse an
#                installed CUDA torch with USE_SYSTEM_SITE_PACKAGES=1)
#   POLARSTREAM_CUDA  1 / 0 / auto (default): build the CUDA kernels
#   MAX_JOBS     parallel compile jobs (default: all cores)
# A second run with nothing changed (requirements, build files, C++/CUDA sources, torch,
# POLARSTREAM_CUDA) returns at once; any change installs and builds again.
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
stamp=.venv/polarstream-build.sha256
build_inputs() {
  cat requirements.txt setup.py CMakeLists.txt pyproject.toml 2>/dev/null
  find csrc -type f | LC_ALL=C sort | xargs cat
  echo "POLARSTREAM_CUDA=${POLARSTREAM_CUDA:-auto}"
  .venv/bin/python -c "import torch; print(torch.__version__)"
}
fingerprint=$(build_inputs | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$fingerprint" ] \
   && .venv/bin/python -c "import polarstream.ops" 2>/dev/null; then
  echo "polarstream is up to date (nothing changed since the last build; remove $stamp to rebuild)"
  exit 0
fi
rm -f "$stamp"
"${pip[@]}" -r requirements.txt
MAX_JOBS=${MAX_JOBS:-$(nproc)} "${pip[@]}" --no-build-isolation -e .
.venv/bin/python -c "import polarstream.ops as o; print('polarstream built; CUDA kernels:', o.cuda_kernels_built())"
echo "$fingerprint" > "$stamp"
