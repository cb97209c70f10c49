#!/usr/bin/env bash
# Compile the portable core for the Arduino Uno's ATmega328P with avr-gcc, warnings as errors,
# and print its flash and RAM use (linked with a board that does nothing: tests/avr_size.cpp).
# The board layer itself needs the Arduino core: see README.md, "Building and flashing".
set -euo pipefail
cd "$(dirname "$0")"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
avr-g++ -mmcu=atmega328p -Os -std=gnu++11 -fno-exceptions -fno-rtti -fno-threadsafe-statics \
    -ffunction-sections -fdata-sections -Wl,--gc-sections -Wall -Wextra -Werror \
    -Icore/src tests/avr_size.cpp core/src/*.cpp -o "$out/core.elf"
avr-size -C --mcu=atmega328p "$out/core.elf"
