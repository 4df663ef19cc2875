# A project outside ooc that uses the installed package, as a user's renderer would.
cmake_minimum_required(VERSION 3.18)
project(ooc_consumer LANGUAGES CXX)
find_package(ooc CONFIG REQUIRED)
add_executable(consumer consumer.cpp)
target_link_libraries(consumer PRIVATE ooc::ooc)
