#include "protocol.h"

#include <string.h>

#include "cobs.h"
#include "crc16.h"

namespace kobot {

size_t put_sensor(uint8_t* out, const SensorReport& r) {
    put_u32(out, r.time_ms);
    put_u16(out + 4, r.cmd_seq);
    out[6] = r.flags;
    for (int i = 0; i < 4; i++) put_u16(out + 7 + 2 * i, r.floor[i]);
    put_u32(out + 15, static_cast<uint32_t>(r.encoder_left));
    put_u32(out + 19, static_cast<uint32_t>(r.encoder_right));
    for (int i = 0; i < kRabSensors; i++) {
        out[23 + 3 * i] = r.rab[i].kind;
        put_u16(out + 24 + 3 * i, r.rab[i].kind == kRabNone ? 0 : r.rab[i].range_mm);
    }
    return body::kSensor;
}

size_t put_hello_reply(uint8_t* out, uint8_t protocol_version, const uint8_t firmware[3], uint16_t echo) {
    out[0] = protocol_version;
    out[1] = firmware[0];
    out[2] = firmware[1];
    out[3] = firmware[2];
    put_u16(out + 4, echo);
    return body::kHelloReply;
}

size_t put_error(uint8_t* out, uint8_t code, const char* text) {
    out[0] = code;
    size_t n = text ? strlen(text) : 0;
    if (n > kMaxErrorText) n = kMaxErrorText;
    memcpy(out + 1, text, n);
    return 1 + n;
}

size_t encode_frame(const Header& h, const uint8_t* body, size_t body_len, uint8_t* out) {
    uint8_t payload[kMaxPayload];
    if (kHeaderSize + body_len + kCrcSize > sizeof payload) return 0;
    payload[0] = h.version;
    payload[1] = h.type;
    put_u16(payload + 2, h.seq);
    if (body_len) memcpy(payload + kHeaderSize, body, body_len);
    size_t n = kHeaderSize + body_len;
    put_u16(payload + n, crc16(payload, n));
    n += kCrcSize;
    size_t len = cobs_encode(payload, n, out, kMaxEncoded);
    if (len == 0) return 0;
    out[len] = 0;
    return len + 1;
}

}  // namespace kobot
