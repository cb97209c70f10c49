// Consistent Overhead Byte Stuffing (docs/mcu-protocol.md section 2), without the delimiter.
#ifndef KOBOT_COBS_H
#define KOBOT_COBS_H

#include <stddef.h>
#include <stdint.h>

namespace kobot {

// Encodes len bytes of in into out, which holds cap bytes.  Returns the encoded length (no 0x00
// in it), or 0 when it does not fit.
size_t cobs_encode(const uint8_t* in, size_t len, uint8_t* out, size_t cap);

// Decodes len bytes of in (no delimiter) into out, which holds cap bytes.  Returns the decoded
// length, or -1 when in is not a valid encoding (a zero byte, a code pointing past the end) or the
// result does not fit.
int cobs_decode(const uint8_t* in, size_t len, uint8_t* out, size_t cap);

}  // namespace kobot

#endif
