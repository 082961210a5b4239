"""Build of polarstream and its native extension ``polarstream._C``.

The CPU kernels are always built. The CUDA kernels are added when torch was built with CUDA and
nvcc is found; set ``POLARSTREAM_CUDA=1`` to require them (also on a machine without a GPU, e.g.
for a compile check) or ``POLARSTREAM_CUDA=0`` to skip them. ``MAX_JOBS`` sets ninja's parallelism.
"""

import glob
import os
import shutil

import torch
from setuptools import find_packages, setup
from torch.utils.cpp_extension import CUDA_HOME, BuildExtension, CppExtension, CUDAExtension

ROOT = os.path.dirname(os.path.abspath(__file__))


def want_cuda() -> bool:
    """Decide from POLARSTREAM_CUDA (1/0/auto) whether to compile the CUDA sources."""
    choice = os.environ.get("POLARSTREAM_CUDA", "auto").lower()
    available = CUDA_HOME is not None and shutil.which("nvcc", path=os.path.join(CUDA_HOME, "bin")) is not None
    if choice in ("1", "true", "on"):
        if not available:
            raise RuntimeError("POLARSTREAM_CUDA=1 but nvcc was not found (set CUDA_HOME)")
        return True
    if choice in ("0", "false", "off"):
        return False
    return available and torch.version.cuda is not None


def sources(pattern: str) -> list:
    return sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, pattern)))


def extension():
    cpp = sources("csrc/*.cpp") + sources("csrc/cpu/*.cpp")
    cxx_flags = ["-O3", "-std=c++17", "-fdiagnostics-color=always"]
    if not want_cuda():
        return CppExtension("polarstream._C", cpp, extra_compile_args={"cxx": cxx_flags + ["-fopenmp"]},
                            extra_link_args=["-fopenmp"], py_limited_api=True)
    nvcc_flags = ["-O3", "-std=c++17", "--expt-relaxed-constexpr", "-lineinfo"]
    include_dirs = []
    if torch.version.cuda is None:
        # torch's CPU wheel lacks one generated CUDA header; an empty stand-in suffices to compile.
        include_dirs.append(os.path.join(ROOT, "csrc", "cuda", "cpu_wheel_shim"))
    return CUDAExtension("polarstream._C", cpp + sources("csrc/cuda/*.cu"), include_dirs=include_dirs,
                         extra_compile_args={"cxx": cxx_flags + ["-fopenmp", "-DPOLARSTREAM_WITH_CUDA"],
                                             "nvcc": nvcc_flags + ["-DPOLARSTREAM_WITH_CUDA"]},
                         extra_link_args=["-fopenmp"], py_limited_api=True)


setup(
    name="polarstream",
    version="0.1.0",
    description="Streaming lidar detection and segmentation on polar pillars (PolarStream)",
    packages=find_packages(include=["polarstream", "polarstream.*"]),
    python_requires=">=3.10",
    install_requires=["torch>=2.4", "numpy"],
    ext_modules=[extension()],
    cmdclass={"build_ext": BuildExtension.with_options(use_ninja=True)},
    entry_points={"console_scripts": ["polarstream = polarstream.cli:main"]},
    options={"bdist_wheel": {"py_limited_api": "cp310"}},
)
