#!/usr/bin/env bash
# The core's unit tests on 32-bit ARM, Thumb code: built by Debian's armhf cross compiler (its
# default is Thumb-2, where function addresses are odd) with ASan and UBSan, and run under
# qemu-user-static as a Cortex-A7. A Cortex-M microcontroller runs Thumb code only; the wire's
# fields sit at odd offsets (tests/test_core.cpp checks every access at any address).
# Needs g++-arm-linux-gnueabihf, libasan8-armhf-cross, libubsan1-armhf-cross, qemu-user-static.
set -euo pipefail
cd "$(dirname "$0")"
build=build/armhf
cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=arm-linux-gnueabihf-g++ \
    >/dev/null
cmake --build "$build" -j 2 --target core_tests >/dev/null
echo "firmware/check-armhf.sh: $(arm-linux-gnueabihf-g++ --version | head -1), $(file -b "$build/core_tests" | cut -d, -f1-2)"
# LeakSanitizer cannot start its tracer thread under qemu: ASan and UBSan stay on
ASAN_OPTIONS=detect_leaks=0 QEMU_CPU=cortex-a7 qemu-arm-static -L /usr/arm-linux-gnueabihf "$build/core_tests" |
    tail -1
