# Host build of the firmware core: the unit tests (under AddressSanitizer and
# UndefinedBehaviorSanitizer) and kobot-mcu-sim, the core on a pseudo-terminal against a
# simulated robot.  The board layer (board/) is built with the board's own toolchain: README.md.
#
#   cmake -S firmware -B build/firmware && cmake --build build/firmware && ctest --test-dir build/firmware
cmake_minimum_required(VERSION 3.16)
project(kobot_firmware CXX)

set(CMAKE_CXX_STANDARD 11)  # what avr-gcc's Arduino toolchain compiles
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

option(KOBOT_SANITIZE "build with -fsanitize=address,undefined" ON)
if(KOBOT_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()
add_compile_options(-Wall -Wextra -Wpedantic -Werror)

file(GLOB CORE_SOURCES CONFIGURE_DEPENDS core/src/*.cpp)
add_library(kobot_core STATIC ${CORE_SOURCES})
target_include_directories(kobot_core PUBLIC core/src)
# the core must build without anything a microcontroller lacks; and no cast may raise a
# pointer's alignment (-Wcast-align=strict warns on every target, not only where it traps): the
# wire's fields sit at odd offsets, so they are assembled from bytes (tests/test_core.cpp)
target_compile_options(kobot_core PRIVATE -fno-exceptions -fno-rtti -Wconversion -Wshadow -Wcast-align=strict)

add_executable(kobot-mcu-sim host/sim_main.cpp host/sim_board.cpp)
target_link_libraries(kobot-mcu-sim PRIVATE kobot_core)

add_executable(core_tests tests/test_core.cpp)
target_link_libraries(core_tests PRIVATE kobot_core)
target_compile_definitions(core_tests PRIVATE KOBOT_DOC="${CMAKE_CURRENT_SOURCE_DIR}/../docs/mcu-protocol.md")

enable_testing()
add_test(NAME core_tests COMMAND core_tests)
