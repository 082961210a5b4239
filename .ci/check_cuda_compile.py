"""Compiles every csrc/cuda/*.cu to PTX objects (no ptxas, no link, no GPU needed): a compile check.

Uses torch's include folders and the shim for torch's CPU wheel; exits non-zero on any error.
Usage: python .ci/check_cuda_compile.py [--arch 90] [--jobs N]
"""

import argparse
import concurrent.futures
import glob
import os
import subprocess
import sys
import tempfile

from torch.utils import cpp_extension

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def nvcc_command(source, output, arch):
    includes = [os.path.join(ROOT, "csrc", "cuda", "cpu_wheel_shim")] + cpp_extension.include_paths()
    return (["nvcc", "-c", source, "-o", output, "-std=c++20", "-O1", "--expt-relaxed-constexpr",
             "--fmad=false",
             f"-gencode=arch=compute_{arch},code=compute_{arch}", "-Xcompiler", "-fPIC",
             "-D__CUDA_NO_HALF_OPERATORS__", "-D__CUDA_NO_HALF_CONVERSIONS__",
             "-D__CUDA_NO_BFLOAT16_CONVERSIONS__", "-D__CUDA_NO_HALF2_OPERATORS__",
             "-DTORCH_EXTENSION_NAME=_C"] + [f"-I{p}" for p in includes])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arch", default="90", help="SM architecture to compile for (default 90)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count(), help="parallel nvcc processes")
    args = parser.parse_args()
    sources = sorted(glob.glob(os.path.join(ROOT, "csrc", "cuda", "*.cu")))
    with tempfile.TemporaryDirectory() as out, concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        runs = {src: pool.submit(subprocess.run, nvcc_command(src, os.path.join(out, os.path.basename(src) + ".o"), args.arch),
                                 capture_output=True, text=True) for src in sources}
        failed = 0
        for src, future in runs.items():
            result = future.result()
            status = "ok" if result.returncode == 0 else "FAILED"
            print(f"{status:6s} {os.path.relpath(src, ROOT)}")
            if result.returncode != 0:
                failed += 1
                print(result.stderr[-6000:])
    print(f"{len(sources) - failed} of {len(sources)} CUDA sources compiled")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
