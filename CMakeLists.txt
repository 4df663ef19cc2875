cmake_minimum_required(VERSION 3.18)
project(ooc VERSION 0.1.0 DESCRIPTION "Out-of-core HLBVH construction and path tracing" LANGUAGES CXX)

if(CMAKE_PROJECT_NAME STREQUAL PROJECT_NAME)
  set(OOC_IS_TOP_LEVEL ON)
else()
  set(OOC_IS_TOP_LEVEL OFF)
endif()

option(OOC_BUILD_TESTS "Build the doctest suite" ${OOC_IS_TOP_LEVEL})
option(OOC_BUILD_BENCH "Build the Google Benchmark binaries" ${OOC_IS_TOP_LEVEL})
option(OOC_BUILD_EXAMPLES "Build ooc_trace and the examples" ${OOC_IS_TOP_LEVEL})
option(OOC_SANITIZE "Build tests and examples with AddressSanitizer and UBSan" OFF)

if(OOC_IS_TOP_LEVEL AND NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
find_package(OpenMP REQUIRED)
find_package(glm CONFIG REQUIRED)
find_package(tinyobjloader CONFIG REQUIRED)

# The library: headers only.
add_library(ooc INTERFACE)
add_library(ooc::ooc ALIAS ooc)
target_include_directories(ooc INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(ooc INTERFACE cxx_std_17)
target_link_libraries(ooc INTERFACE OpenMP::OpenMP_CXX glm::glm tinyobjloader::tinyobjloader)
# Where built-in scenes find their shipped models (data/): the source tree in a build,
# share/ooc once installed.
target_compile_definitions(ooc INTERFACE
  $<BUILD_INTERFACE:OOC_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data">
  $<INSTALL_INTERFACE:OOC_DATA_DIR="$<INSTALL_PREFIX>/${CMAKE_INSTALL_DATADIR}/ooc">)

install(TARGETS ooc EXPORT oocTargets)
install(DIRECTORY include/ooc DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(FILES data/stanford-bunny.obj data/README.md DESTINATION ${CMAKE_INSTALL_DATADIR}/ooc)
install(EXPORT oocTargets NAMESPACE ooc:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/ooc)
configure_package_config_file(cmake/oocConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/oocConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/ooc)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/oocConfigVersion.cmake
  COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/oocConfig.cmake ${CMAKE_CURRENT_BINARY_DIR}/oocConfigVersion.cmake
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/ooc)

# Flags for the project's own binaries (never propagated to consumers).
add_library(ooc_build_flags INTERFACE)
target_compile_options(ooc_build_flags INTERFACE -Wall -Wextra -Wpedantic)
if(OOC_SANITIZE)
  target_compile_options(ooc_build_flags INTERFACE -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  target_link_options(ooc_build_flags INTERFACE -fsanitize=address,undefined)
endif()

if(OOC_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(OOC_BUILD_BENCH)
  add_subdirectory(bench)
endif()
if(OOC_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
