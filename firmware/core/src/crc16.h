// CRC-16/CCITT-FALSE (docs/mcu-protocol.md section 3): poly 0x1021, init 0xFFFF, no reflection,
// no final xor; check value 0x29B1 over ASCII "123456789".
#ifndef KOBOT_CRC16_H
#define KOBOT_CRC16_H

#include <stddef.h>
#include <stdint.h>

namespace kobot {

const uint16_t kCrcInit = 0xFFFF;

// The CRC of len bytes, continuing from crc (kCrcInit for a fresh one).
uint16_t crc16(const uint8_t* data, size_t len, uint16_t crc = kCrcInit);

}  // namespace kobot

#endif
