#include "crc16.h"

namespace kobot {

// Bitwise: 128 bytes of flash less than a table, and fast enough for 3 kB/s on an 8-bit MCU.
uint16_t crc16(const uint8_t* data, size_t len, uint16_t crc) {
    while (len--) {
        // unsigned: a byte promotes to int, and 0xff << 8 overflows the ATmega's 16-bit int
        crc = static_cast<uint16_t>(crc ^ (static_cast<unsigned>(*data++) << 8));
        for (int i = 0; i < 8; i++) {
            crc = (crc & 0x8000) ? static_cast<uint16_t>((crc << 1) ^ 0x1021) : static_cast<uint16_t>(crc << 1);
        }
    }
    return crc;
}

}  // namespace kobot
