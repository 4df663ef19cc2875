find_package(benchmark CONFIG REQUIRED)
# One Google Benchmark binary per bench/bench_*.cpp.
file(GLOB OOC_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cpp)
foreach(source ${OOC_BENCH_SOURCES})
  get_filename_component(name ${source} NAME_WE)
  add_executable(${name} ${source})
  target_link_libraries(${name} PRIVATE ooc::ooc ooc_build_flags benchmark::benchmark)
endforeach()
