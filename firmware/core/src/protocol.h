// Protocol v1 messages and their wire layout (docs/mcu-protocol.md sections 4 to 6, 9).
// Every field little-endian and packed; a payload is header | body | crc16.
#ifndef KOBOT_PROTOCOL_H
#define KOBOT_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

namespace kobot {

const uint8_t kProtocolVersion = 1;
const size_t kMaxFrame = 64;        // encoded frame including its 0x00 delimiter
const size_t kMaxEncoded = kMaxFrame - 1;
const size_t kHeaderSize = 4;
const size_t kCrcSize = 2;
const size_t kMaxPayload = 62;      // header + body + crc: COBS adds one byte, so 62 encode into 63
const size_t kMaxErrorText = 40;

namespace msg {
const uint8_t kHello = 0x01;
const uint8_t kHelloReply = 0x02;
const uint8_t kSensor = 0x10;
const uint8_t kWheels = 0x20;
const uint8_t kHeartbeat = 0x30;
const uint8_t kError = 0x7F;
}  // namespace msg

namespace body {
const size_t kHello = 4;
const size_t kHelloReply = 6;
const size_t kSensor = 47;
const size_t kWheels = 4;
const size_t kHeartbeat = 0;
}  // namespace body

namespace err {
const uint8_t kBadFrame = 0x01;
const uint8_t kUnknownType = 0x02;
const uint8_t kBadLength = 0x03;
const uint8_t kUnsupportedVersion = 0x04;
const uint8_t kWatchdog = 0x10;
const uint8_t kMotorFault = 0x11;
const uint8_t kSensorFault = 0x12;
const uint8_t kLowBattery = 0x13;
const uint8_t kInternal = 0x7F;
}  // namespace err

// SENSOR flags
const uint8_t kFlagWatchdog = 0x01;  // the deadman stopped the motors; cleared by the next WHEELS
const uint8_t kFlagCmdValid = 0x02;  // cmd_seq is the seq of a WHEELS applied since the last HELLO

// Range-and-bearing kinds
const uint8_t kRabNone = 0;
const uint8_t kRabObstacle = 1;
const uint8_t kRabRobot = 2;
const int kRabSensors = 8;

struct Rab {
    uint8_t kind;
    uint16_t range_mm;
};

struct SensorReport {
    uint32_t time_ms;
    uint16_t cmd_seq;
    uint8_t flags;
    uint16_t floor[4];  // front, back, left, right
    int32_t encoder_left;
    int32_t encoder_right;
    Rab rab[kRabSensors];  // sensors at 0, 45, ..., 315 deg, counter-clockwise from forward
};

struct Header {
    uint8_t version;
    uint8_t type;
    uint16_t seq;
};

// Little-endian field access.
inline void put_u16(uint8_t* p, uint16_t v) {
    p[0] = static_cast<uint8_t>(v);
    p[1] = static_cast<uint8_t>(v >> 8);
}
inline void put_u32(uint8_t* p, uint32_t v) {
    put_u16(p, static_cast<uint16_t>(v));
    put_u16(p + 2, static_cast<uint16_t>(v >> 16));
}
// unsigned: a byte promotes to int, and 0xff << 8 overflows the ATmega's 16-bit int
inline uint16_t get_u16(const uint8_t* p) {
    return static_cast<uint16_t>(p[0] | (static_cast<unsigned>(p[1]) << 8));
}
inline int16_t get_i16(const uint8_t* p) { return static_cast<int16_t>(get_u16(p)); }

// Body encoders: write the body into out (room for its fixed size) and return its length.
size_t put_sensor(uint8_t* out, const SensorReport& r);
size_t put_hello_reply(uint8_t* out, uint8_t protocol_version, const uint8_t firmware[3], uint16_t echo);
// ERROR: code and at most kMaxErrorText bytes of text (a longer one is cut).
size_t put_error(uint8_t* out, uint8_t code, const char* text);

// One complete frame (COBS-encoded payload plus the 0x00 delimiter) into out (kMaxFrame bytes).
// Returns its length, or 0 when the body is too long for a frame.
size_t encode_frame(const Header& h, const uint8_t* body, size_t body_len, uint8_t* out);

}  // namespace kobot

#endif
