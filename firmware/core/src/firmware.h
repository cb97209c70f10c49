// The microcontroller's side of protocol v1 (docs/mcu-protocol.md): the session, sequence
// numbers, heartbeats, error reports, the 300 ms motor deadman and the wheel controller, on top of
// a Board.  Call receive() with every byte from the host and tick() at least once a millisecond.
#ifndef KOBOT_FIRMWARE_H
#define KOBOT_FIRMWARE_H

#include <stddef.h>
#include <stdint.h>

#include "board.h"
#include "protocol.h"
#include "receiver.h"
#include "wheels.h"

namespace kobot {

struct FirmwareConfig {
    uint8_t protocol_version;      // kProtocolVersion (the host build may pretend another, for tests)
    uint8_t firmware_version[3];   // major, minor, patch
    uint16_t report_period_ms;     // SENSOR every this often once a session is up
    uint16_t deadman_ms;           // motors stop this long after the last WHEELS or HEARTBEAT
    uint16_t heartbeat_period_ms;  // HEARTBEAT every this often before the first HELLO
    uint16_t error_interval_ms;    // at most one ERROR per rejection code in this time
    WheelConfig wheels;
};

FirmwareConfig default_config();

// What the core counts; the host build prints them, a board may show them on a debug port.
struct Counters {
    uint32_t frames_rx;       // CRC-valid frames in our version, of any type
    uint32_t crc_errors;
    uint32_t malformed;       // bad COBS, too short, oversize
    uint32_t unknown_type;
    uint32_t bad_length;
    uint32_t bad_version;     // a frame other than HELLO in another protocol version
    uint32_t ignored;         // WHEELS and HEARTBEAT before the first HELLO
    uint32_t frames_lost;     // from gaps in the host's sequence numbers
    uint32_t frames_tx;
    uint32_t tx_dropped;      // frames that did not fit the transmit buffer
    uint32_t watchdog_trips;
    uint32_t hellos;
    uint32_t wheels_applied;  // every WHEELS applied
    uint32_t wheel_changes;   // every applied WHEELS and every stop (the host build reports these)
};

class Firmware {
  public:
    Firmware(Board& board, const FirmwareConfig& config);

    void receive(const uint8_t* data, size_t len, uint32_t now_ms);
    void tick(uint32_t now_ms);

    const Counters& counters() const { return count_; }
    bool streaming() const { return streaming_; }
    bool armed() const { return armed_; }
    uint8_t flags() const;
    // The wheel speeds (mm/s) the motors are being driven at, after clamping.
    int16_t target(int side) const { return wheels_.target(side); }
    const WheelController& wheels() const { return wheels_; }

  private:
    void handle(const uint8_t* payload, size_t len, uint32_t now_ms);
    void apply_wheels(int16_t left, int16_t right, uint16_t seq, uint32_t now_ms);
    void stop_motors();
    void send(uint8_t type, const uint8_t* body, size_t len);
    void send_error(uint8_t code, const char* text);
    void reject(int which);  // counted now, reported by flush_rejections
    void flush_rejections(uint32_t now_ms);
    void report(uint32_t now_ms);

    Board& board_;
    FirmwareConfig config_;
    Receiver rx_;
    WheelController wheels_;
    Counters count_;
    uint16_t tx_seq_;
    bool need_delimiter_;  // a frame went out short: end the fragment before the next one
    bool have_rx_seq_;
    uint16_t rx_seq_;
    bool streaming_;       // a HELLO in our version arrived since boot
    bool cmd_valid_;       // a WHEELS was applied since the last HELLO
    uint16_t cmd_seq_;
    bool armed_;           // the deadman guards a non-zero speed
    bool tripped_;         // the deadman stopped the motors; cleared by the next WHEELS
    uint32_t last_cmd_ms_;
    uint32_t next_report_ms_;
    uint32_t next_heartbeat_ms_;
    // rejections waiting to be reported: BAD_FRAME, UNKNOWN_TYPE, BAD_LENGTH, UNSUPPORTED_VERSION
    uint32_t pending_[4];
    uint32_t last_error_ms_[4];
    bool error_sent_[4];
};

}  // namespace kobot

#endif
