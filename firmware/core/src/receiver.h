// The receiving half of the framing: a byte stream in, CRC-checked payloads out
// (docs/mcu-protocol.md section 2).  Resynchronises at every 0x00, never holds more than one
// frame, and no input can make it read or write out of bounds.
#ifndef KOBOT_RECEIVER_H
#define KOBOT_RECEIVER_H

#include <stddef.h>
#include <stdint.h>

#include "protocol.h"

namespace kobot {

class Receiver {
  public:
    enum Result {
        kNothing,    // no frame completed (a byte of a frame, an empty frame, the end of an oversize run)
        kFrame,      // payload() holds a CRC-valid header and body
        kMalformed,  // bad COBS, too short, or a run longer than a frame (counted once per run)
        kBadCrc,     // well-formed, but the CRC does not match
    };

    Receiver() { reset(); }

    // Forget any partial frame.
    void reset() {
        len_ = 0;
        skipping_ = false;
        payload_len_ = 0;
    }

    Result feed(uint8_t byte);

    // After kFrame: header and body, without the CRC.
    const uint8_t* payload() const { return payload_; }
    size_t payload_len() const { return payload_len_; }

  private:
    uint8_t buf_[kMaxEncoded];
    size_t len_;
    bool skipping_;  // inside an oversize run: drop bytes up to the next delimiter
    uint8_t payload_[kMaxPayload];
    size_t payload_len_;
};

}  // namespace kobot

#endif
