find_package(doctest CONFIG REQUIRED)
# Embree builds the reference trees and closest hits the tests compare against (a test
# dependency only: ooc::ooc never links it).
find_package(embree 3 CONFIG REQUIRED)

# One doctest binary over every tests/test_*.cpp; each test source runs on every back end
# through tests/backends.hpp.
file(GLOB OOC_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
add_executable(ooc_tests main.cpp ${OOC_TEST_SOURCES})
target_link_libraries(ooc_tests PRIVATE ooc::ooc ooc_build_flags doctest::doctest embree)
target_include_directories(ooc_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(ooc_tests PRIVATE OOC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# The shared test models (the six meshes of alecjacobson/common-3d-test-models) sit beside
# the repository in the project's workspace; elsewhere the tests that need them are left out.
set(OOC_TEST_MODELS_DIR "${PROJECT_SOURCE_DIR}/../shared/models" CACHE PATH "Folder of the shared test models")
if(EXISTS "${OOC_TEST_MODELS_DIR}/cow.obj")
  target_compile_definitions(ooc_tests PRIVATE OOC_MODELS_DIR="${OOC_TEST_MODELS_DIR}")
else()
  message(STATUS "ooc: no test models in ${OOC_TEST_MODELS_DIR}; the tests that load them are left out")
endif()

add_test(NAME ooc_tests COMMAND ooc_tests)
# The same suite once more in the debug mode of the CPU SIMT back end: every phase runs its
# threads in a shuffled order, shared storage starts poisoned.
add_test(NAME ooc_tests_shuffled COMMAND ooc_tests)
# ctest -j runs both suites at once, each with a thread per core: OpenMP threads that spin
# while they wait for work would then take the cores from the other suite's (measured: ~90%
# of a loaded run spent spinning). Waiting threads sleep instead; results do not change.
set_tests_properties(ooc_tests PROPERTIES ENVIRONMENT "OMP_WAIT_POLICY=passive")
set_tests_properties(ooc_tests_shuffled PROPERTIES ENVIRONMENT "OOC_TEST_SHUFFLE=1;OMP_WAIT_POLICY=passive")

# Every public header compiles on its own: one translation unit per header.
file(GLOB_RECURSE OOC_PUBLIC_HEADERS CONFIGURE_DEPENDS RELATIVE ${PROJECT_SOURCE_DIR}/include
     ${PROJECT_SOURCE_DIR}/include/ooc/*.hpp)
set(OOC_HEADER_TUS)
foreach(header ${OOC_PUBLIC_HEADERS})
  string(MAKE_C_IDENTIFIER ${header} id)
  set(tu ${CMAKE_CURRENT_BINARY_DIR}/header_check/${id}.cpp)
  file(CONFIGURE OUTPUT ${tu} CONTENT "#include \"${header}\"\n#include \"${header}\"\n")
  list(APPEND OOC_HEADER_TUS ${tu})
endforeach()
add_library(ooc_header_check OBJECT ${OOC_HEADER_TUS})
target_link_libraries(ooc_header_check PRIVATE ooc::ooc ooc_build_flags)
add_dependencies(ooc_tests ooc_header_check)

# An outside project finds the installed package and links ooc::ooc.
add_test(NAME install_consumer
         COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -DBINARY_DIR=${PROJECT_BINARY_DIR}
                 -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/install_consumer
                 -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run_consumer.cmake)

# ooc_trace as users run it: statistics on a real model, exit code 2 on bad input.
if(OOC_BUILD_EXAMPLES)
  add_test(NAME ooc_trace_cli
           COMMAND ${CMAKE_COMMAND} -DOOC_TRACE=$<TARGET_FILE:ooc_trace> -DMODEL=${PROJECT_SOURCE_DIR}/data/stanford-bunny.obj
                   -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/ooc_trace_cli -P ${CMAKE_CURRENT_SOURCE_DIR}/cli/check_ooc_trace.cmake)
  # The README's shortest program runs and its rays hit the bunny.
  add_test(NAME minimal_example COMMAND minimal ${PROJECT_SOURCE_DIR}/data/stanford-bunny.obj)
  set_tests_properties(minimal_example PROPERTIES PASS_REGULAR_EXPRESSION "ray 3 hits triangle")
endif()

# The speed/accuracy study (bench/study_tradeoffs.cpp) runs its quick sweep and writes its
# table, and its plots where gnuplot is installed, so that it cannot rot.
if(OOC_BUILD_BENCH)
  add_test(NAME study_tradeoffs_quick
           COMMAND ${CMAKE_COMMAND} -DSTUDY=$<TARGET_FILE:study_tradeoffs>
                   -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/study_tradeoffs_quick
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/cli/check_study_tradeoffs.cmake)
  set_tests_properties(study_tradeoffs_quick PROPERTIES ENVIRONMENT "OMP_WAIT_POLICY=passive")
endif()
