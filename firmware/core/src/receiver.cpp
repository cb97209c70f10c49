#include "receiver.h"

#include "cobs.h"
#include "crc16.h"

namespace kobot {

Receiver::Result Receiver::feed(uint8_t byte) {
    if (byte != 0) {
        if (skipping_) return kNothing;
        if (len_ == sizeof buf_) {  // a 64th byte without a delimiter: not a frame
            len_ = 0;
            skipping_ = true;
            return kMalformed;
        }
        buf_[len_++] = byte;
        return kNothing;
    }
    if (skipping_) {
        skipping_ = false;
        return kNothing;
    }
    size_t len = len_;
    len_ = 0;
    if (len == 0) return kNothing;  // an empty frame: a sender's extra delimiter
    int n = cobs_decode(buf_, len, payload_, sizeof payload_);
    if (n < static_cast<int>(kHeaderSize + kCrcSize)) return kMalformed;
    size_t body_end = static_cast<size_t>(n) - kCrcSize;
    if (crc16(payload_, body_end) != get_u16(payload_ + body_end)) return kBadCrc;
    payload_len_ = body_end;
    return kFrame;
}

}  // namespace kobot
