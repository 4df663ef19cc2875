find_package(CLI11 CONFIG REQUIRED)
add_executable(ooc_trace ooc_trace.cpp)
find_package(nlohmann_json CONFIG REQUIRED)
target_link_libraries(ooc_trace PRIVATE ooc::ooc ooc_build_flags CLI11::CLI11 nlohmann_json::nlohmann_json)
# --check compares with Embree's closest hits through the tests' adapter (Embree is the
# example's dependency, never the library's).
find_package(embree 3 CONFIG REQUIRED)
target_link_libraries(ooc_trace PRIVATE embree)
target_include_directories(ooc_trace PRIVATE ${PROJECT_SOURCE_DIR}/tests)
# The shortest program: load, build through a bounded arena, trace a few rays.
add_executable(minimal minimal.cpp)
target_link_libraries(minimal PRIVATE ooc::ooc ooc_build_flags)
