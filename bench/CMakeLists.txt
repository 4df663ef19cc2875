find_package(benchmark CONFIG REQUIRED)
# Embree is the baseline of the bvh benchmarks (never a dependency of ooc::ooc).
find_package(embree 3 CONFIG REQUIRED)
# One Google Benchmark binary per bench/bench_*.cpp.
file(GLOB OOC_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cpp)
foreach(source ${OOC_BENCH_SOURCES})
  get_filename_component(name ${source} NAME_WE)
  add_executable(${name} ${source})
  target_link_libraries(${name} PRIVATE ooc::ooc ooc_build_flags benchmark::benchmark)
endforeach()
# Benchmarks that build Embree trees share the tests' helper (tests/embree_trees.hpp).
foreach(name bench_build bench_path bench_trace)
  if(TARGET ${name})
    target_link_libraries(${name} PRIVATE embree)
    target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests)
  endif()
endforeach()
# The speed/accuracy study of issue 8 (docs/TRADEOFFS.md): a plain program, since it writes
# tables and gnuplot plots; Embree's builders are its reference points.
add_executable(study_tradeoffs study_tradeoffs.cpp)
target_link_libraries(study_tradeoffs PRIVATE ooc::ooc ooc_build_flags embree)
target_include_directories(study_tradeoffs PRIVATE ${PROJECT_SOURCE_DIR}/tests)
# The shared models beside the repository (the tests' folder, tests/CMakeLists.txt) are
# swept too when they are there; --models DIR names another folder.
set(OOC_TEST_MODELS_DIR "${PROJECT_SOURCE_DIR}/../shared/models" CACHE PATH "Folder of the shared test models")
if(EXISTS "${OOC_TEST_MODELS_DIR}/cow.obj")
  target_compile_definitions(study_tradeoffs PRIVATE OOC_MODELS_DIR="${OOC_TEST_MODELS_DIR}")
endif()
