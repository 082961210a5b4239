"""Compiles csrc/cuda/*.cu to PTX objects (no ptxas, no link, no GPU needed): a compile check.

By default every source goes into one translation unit (a file that includes them all), so that
torch's headers are parsed once: about a minute on 2 cores instead of five. ``--per-file``
compiles each source on its own, which also finds a source that misses an include another one
supplies (the CUDA build on a GPU machine compiles them one by one too).
Uses torch's include folders and the shim for torch's CPU wheel, or with ``--torch-include`` the
headers of another torch (what a GPU machine builds with: torch versions differ in what their
headers include, so only those find every missing include); exits non-zero on any error.
Usage: python .ci/check_cuda_compile.py [--arch 90] [--per-file] [--jobs N] [--torch-include DIR]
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


def torch_includes(torch_include):
    """The include folders: those of ``torch_include`` (another torch's ``torch/include``, e.g.
    the GPU machine's CUDA build), else this torch's with the shim for its CPU wheel."""
    if torch_include is None:
        return [os.path.join(ROOT, "csrc", "cuda", "cpu_wheel_shim")] + cpp_extension.include_paths()
    return [torch_include, os.path.join(torch_include, "torch", "csrc", "api", "include")]


def nvcc_command(source, output, arch, includes):
    return (["nvcc", "-c", source, "-o", output, "-std=c++20", "-O1", "--expt-relaxed-constexpr",
             "--fmad=false",
             f"-gencode=arch=compute_{arch},code=compute_{arch}", "-Xcompiler", "-fPIC",
             "-D__CUDA_NO_HALF_OPERATORS__", "-D__CUDA_NO_HALF_CONVERSIONS__",
             "-D__CUDA_NO_BFLOAT16_CONVERSIONS__", "-D__CUDA_NO_HALF2_OPERATORS__",
             "-DTORCH_EXTENSION_NAME=_C"] + [f"-I{p}" for p in includes])


def compile_all(sources, out, arch, includes, jobs):
    """{label: CompletedProcess}: one nvcc run per source."""
    with concurrent.futures.ThreadPoolExecutor(jobs) as pool:
        runs = {os.path.relpath(src, ROOT): pool.submit(
                    subprocess.run,
                    nvcc_command(src, os.path.join(out, os.path.basename(src) + ".o"), arch,
                                 includes),
                    capture_output=True, text=True)
                for src in sources}
        return {label: future.result() for label, future in runs.items()}


def compile_unity(sources, out, arch, includes):
    """{label: CompletedProcess}: one nvcc run over a file that includes every source."""
    unity = os.path.join(out, "all_cuda_sources.cu")
    with open(unity, "w") as f:
        f.writelines(f'#include "{src}"\n' for src in sources)
    result = subprocess.run(nvcc_command(unity, unity + ".o", arch, includes),
                            capture_output=True, text=True)
    return {f"{len(sources)} sources in one translation unit": result}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arch", default="90", help="SM architecture to compile for (default 90)")
    parser.add_argument("--per-file", action="store_true",
                        help="compile each source on its own (slower; also finds missing includes)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count(),
                        help="parallel nvcc processes with --per-file")
    parser.add_argument("--torch-include", metavar="DIR",
                        help="compile against this torch/include folder (e.g. of the torch the GPU "
                             "machines run: .ci/fetch_torch_headers.sh) instead of this torch's")
    args = parser.parse_args()
    includes = torch_includes(args.torch_include)
    sources = sorted(glob.glob(os.path.join(ROOT, "csrc", "cuda", "*.cu")))
    with tempfile.TemporaryDirectory() as out:
        results = (compile_all(sources, out, args.arch, includes, args.jobs) if args.per_file
                   else compile_unity(sources, out, args.arch, includes))
    failed = 0
    for label, result in results.items():
        status = "ok" if result.returncode == 0 else "FAILED"
        print(f"{status:6s} {label}")
        if result.returncode != 0:
            failed += 1
            print(result.stderr[-6000:])
    print(f"{len(results) - failed} of {len(results)} CUDA compilations passed "
          f"({len(sources)} sources)")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
