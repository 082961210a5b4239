"""Build of polarstream and its native extension ``polarstream._C``.

The CPU kernels are always built. The CUDA kernels are added when torch was built with CUDA and
nvcc is found; set ``POLARSTREAM_CUDA=1`` to require them (also on a machine without a GPU, e.g.
for a compile check) or ``POLARSTREAM_CUDA=0`` to skip them. ``MAX_JOBS`` sets ninja's parallelism.

The C++ sources are compiled in ``MAX_JOBS`` batches (a unity build: each batch is one translation
unit that includes its sources, so torch's headers are parsed once per batch, about 3x faster on
2 cores). ``POLARSTREAM_UNITY_BUILD=0`` compiles each source on its own, so that an edit rebuilds
only its file.
"""

import glob
import os

import torch
from setuptools import find_packages, setup
from torch.utils import cpp_extension
from torch.utils.cpp_extension import BuildExtension, CppExtension, CUDAExtension

ROOT = os.path.dirname(os.path.abspath(__file__))


def find_cuda_home():
    """The CUDA toolkit folder: torch's choice, else $CUDA_HOME, else /usr/local/cuda; or None."""
    for home in (cpp_extension.CUDA_HOME, os.environ.get("CUDA_HOME"), "/usr/local/cuda"):
        if home and os.path.exists(os.path.join(home, "bin", "nvcc")):
            return home
    return None


def want_cuda() -> bool:
    """Decide from POLARSTREAM_CUDA (1/0/auto) whether to compile the CUDA sources."""
    choice = os.environ.get("POLARSTREAM_CUDA", "auto").lower()
    home = find_cuda_home()
    if choice in ("1", "true", "on"):
        if home is None:
            raise RuntimeError("POLARSTREAM_CUDA=1 but nvcc was not found (set CUDA_HOME)")
        # torch's CPU wheel leaves CUDA_HOME unset; the compile check needs it.
        cpp_extension.CUDA_HOME = home
        if not torch.cuda.is_available():  # no GPU to read the architecture from
            os.environ.setdefault("TORCH_CUDA_ARCH_LIST", "8.0;9.0")
        return True
    if choice in ("0", "false", "off"):
        return False
    return home is not None and torch.version.cuda is not None


def sources(pattern: str) -> list:
    return sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, pattern)))


def unity_sources(files: list) -> list:
    """``files`` as ``MAX_JOBS`` (default: all cores) generated batch files under build/unity/,
    each including its share; a batch file is rewritten only when its content changes."""
    jobs = max(1, int(os.environ.get("MAX_JOBS") or os.cpu_count() or 1))
    count = min(jobs, len(files))
    folder = os.path.join(ROOT, "build", "unity")
    os.makedirs(folder, exist_ok=True)
    batches = []
    for b in range(count):
        path = os.path.join(folder, f"batch_{b}_of_{count}.cpp")
        text = "".join(f'#include "{os.path.join(ROOT, f)}"\n' for f in files[b::count])
        if not os.path.exists(path) or open(path).read() != text:
            with open(path, "w") as out:
                out.write(text)
        batches.append(os.path.relpath(path, ROOT))
    return batches


def extension():
    cpp = (sources("csrc/*.cpp") + sources("csrc/host/*.cpp") + sources("csrc/cpu/*.cpp")
           + sources("csrc/autograd/*.cpp"))
    if os.environ.get("POLARSTREAM_UNITY_BUILD", "1").lower() not in ("0", "false", "off"):
        cpp = unity_sources(cpp)
    # No floating-point contraction (fused multiply-add) on either backend: the box geometry and
    # grid math shared by the CPU and CUDA kernels then round alike (docs/nms.md).
    cxx_flags = ["-O3", "-fdiagnostics-color=always", "-ffp-contract=off"]
    if not want_cuda():
        return CppExtension("polarstream._C", cpp, extra_compile_args={"cxx": cxx_flags + ["-fopenmp"]},
                            extra_link_args=["-fopenmp"], py_limited_api=True)
    nvcc_flags = ["-O3", "--expt-relaxed-constexpr", "-lineinfo", "--fmad=false"]
    include_dirs = []
    if torch.version.cuda is None:
        # torch's CPU wheel lacks one generated CUDA header; an empty stand-in suffices to compile.
        include_dirs.append(os.path.join(ROOT, "csrc", "cuda", "cpu_wheel_shim"))
    return CUDAExtension("polarstream._C", cpp + sources("csrc/cuda/*.cu"), include_dirs=include_dirs,
                         extra_compile_args={"cxx": cxx_flags + ["-fopenmp"],
                                             "nvcc": nvcc_flags},
                         extra_link_args=["-fopenmp"], py_limited_api=True)


setup(
    name="polarstream",
    version="0.1.0",
    description="Streaming lidar detection and segmentation on polar pillars (PolarStream)",
    packages=find_packages(include=["polarstream", "polarstream.*"]),
    package_data={"polarstream": ["weights/*.pt", "weights/*.json"]},
    python_requires=">=3.10",
    install_requires=["torch>=2.4", "numpy"],
    ext_modules=[extension()],
    cmdclass={"build_ext": BuildExtension.with_options(use_ninja=True)},
    entry_points={"console_scripts": ["polarstream = polarstream.cli:main"]},
    options={"bdist_wheel": {"py_limited_api": "cp310"}},
)
