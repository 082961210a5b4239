# Builds polarstream's operators as a shared library for libtorch C++ users:
#   cmake -S . -B build -DCMAKE_PREFIX_PATH="$(python -c 'import torch; print(torch.utils.cmake_prefix_path)')"
#   cmake --build build -j && ./build/polarstream_example && cmake --install build --prefix <dir>
# (and build/polarstream_stream_sectors, the C++ streaming of an exported sector package)
# (-DCMAKE_UNITY_BUILD=ON compiles the sources in batches, about 3x faster.)
# Then in a C++ project: find_package(polarstream) and link polarstream::polarstream; the ops are
# registered with the dispatcher when the library loads (torch::Dispatcher / torch::jit).
cmake_minimum_required(VERSION 3.18)
project(polarstream VERSION 0.1.0 LANGUAGES CXX)

option(POLARSTREAM_WITH_CUDA "Compile the CUDA kernels" OFF)
if(POLARSTREAM_WITH_CUDA)
  enable_language(CUDA)
endif()

find_package(Torch REQUIRED)
find_package(OpenMP REQUIRED COMPONENTS CXX)

file(GLOB POLARSTREAM_SOURCES CONFIGURE_DEPENDS csrc/*.cpp csrc/host/*.cpp csrc/cpu/*.cpp
     csrc/autograd/*.cpp)
list(REMOVE_ITEM POLARSTREAM_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/csrc/python_module.cpp)
if(POLARSTREAM_WITH_CUDA)
  file(GLOB POLARSTREAM_CUDA_SOURCES CONFIGURE_DEPENDS csrc/cuda/*.cu)
  list(APPEND POLARSTREAM_SOURCES ${POLARSTREAM_CUDA_SOURCES})
  # Each kernel file on its own (a unity build batches the C++ sources only), with the nvcc flags
  # torch's extension build (setup.py) uses: c10::Half / BFloat16 arithmetic, not CUDA's overloads.
  set_source_files_properties(${POLARSTREAM_CUDA_SOURCES} PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
  set(CMAKE_CUDA_STANDARD 17)
  set(POLARSTREAM_NVCC_FLAGS --expt-relaxed-constexpr -D__CUDA_NO_HALF_OPERATORS__
      -D__CUDA_NO_HALF_CONVERSIONS__ -D__CUDA_NO_BFLOAT16_CONVERSIONS__ -D__CUDA_NO_HALF2_OPERATORS__)
endif()

add_library(polarstream SHARED ${POLARSTREAM_SOURCES})
add_library(polarstream::polarstream ALIAS polarstream)
target_compile_features(polarstream PUBLIC cxx_std_17)
target_compile_options(polarstream PRIVATE $<$<COMPILE_LANGUAGE:CXX>:${TORCH_CXX_FLAGS}>)
# No floating-point contraction (fused multiply-add) on either backend, as in setup.py: the box
# geometry and grid math shared by the CPU and CUDA kernels then round alike.
target_compile_options(polarstream PRIVATE $<$<COMPILE_LANGUAGE:CXX>:-ffp-contract=off>
                                           $<$<COMPILE_LANGUAGE:CUDA>:--fmad=false>
                                           $<$<COMPILE_LANGUAGE:CUDA>:${POLARSTREAM_NVCC_FLAGS}>)
target_link_libraries(polarstream PUBLIC ${TORCH_LIBRARIES} PRIVATE OpenMP::OpenMP_CXX)
# The library has no symbols a caller references: keep it linked so its ops get registered.
target_link_options(polarstream INTERFACE "LINKER:--no-as-needed")

add_executable(polarstream_example examples/cpp/pillar_index_example.cpp)
target_link_libraries(polarstream_example PRIVATE polarstream)

# Streams sweeps through a sector package of `polarstream export --format aoti` (docs/deployment.md).
add_executable(polarstream_stream_sectors examples/cpp/stream_sectors.cpp)
target_link_libraries(polarstream_stream_sectors PRIVATE polarstream)

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
install(TARGETS polarstream EXPORT polarstreamTargets LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(EXPORT polarstreamTargets NAMESPACE polarstream::
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/polarstream)
configure_package_config_file(cmake/polarstreamConfig.cmake.in
                              ${CMAKE_CURRENT_BINARY_DIR}/polarstreamConfig.cmake
                              INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/polarstream)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/polarstreamConfigVersion.cmake
                                 COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/polarstreamConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/polarstreamConfigVersion.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/polarstream)
