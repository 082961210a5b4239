#!/usr/bin/env bash
# Fetches the C++ headers of torch VERSION (default: the version the GPU test machines run) into
# DIR/torch/include, from the package registry's wheel (only its include folder is unpacked), so
# that the CUDA sources can be compile-checked against the headers they are built with there:
# headers differ between torch versions in what they include, and a source that relies on an
# include another header brings in by chance builds here and fails there.
# Usage: bash .ci/fetch_torch_headers.sh [VERSION] [DIR]; prints DIR/torch/include.
set -euo pipefail
version=${1:-2.11.0}
dir=${2:-build/torch-$version-headers}
if [ ! -f "$dir/torch/include/torch/library.h" ]; then
  wheels=$(mktemp -d)
  trap 'rm -rf "$wheels"' EXIT
  "${PYTHON:-python3}" -m pip download -q --no-deps --only-binary=:all: --python-version 3.11 \
    --platform manylinux_2_28_x86_64 "torch==$version" -d "$wheels" >&2
  mkdir -p "$dir"
  "${PYTHON:-python3}" - "$wheels"/torch-*.whl "$dir" <<'PY'
import sys, zipfile
wheel, target = sys.argv[1:3]
with zipfile.ZipFile(wheel) as archive:
    archive.extractall(target, [n for n in archive.namelist() if n.startswith("torch/include/")])
PY
fi
echo "$dir/torch/include"
