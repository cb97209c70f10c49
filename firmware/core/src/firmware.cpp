#include "firmware.h"

#include <string.h>

namespace kobot {

namespace {

const uint8_t kRejectCodes[4] = {err::kBadFrame, err::kUnknownType, err::kBadLength, err::kUnsupportedVersion};
enum { kRejectFrame = 0, kRejectType = 1, kRejectLength = 2, kRejectVersion = 3 };

// Decimal digits of v at out; returns the end (no terminator written).
char* put_decimal(char* out, uint32_t v) {
    char digits[10];
    int n = 0;
    do {
        digits[n++] = static_cast<char>('0' + v % 10);
        v /= 10;
    } while (v);
    while (n) *out++ = digits[--n];
    return out;
}

char* put_text(char* out, const char* text) {
    while (*text) *out++ = *text++;
    return out;
}

// true when a (wrapping) millisecond clock has reached deadline
bool reached(uint32_t now, uint32_t deadline) { return static_cast<int32_t>(now - deadline) >= 0; }

}  // namespace

FirmwareConfig default_config() {
    FirmwareConfig c;
    c.protocol_version = kProtocolVersion;
    c.firmware_version[0] = 1;
    c.firmware_version[1] = 0;
    c.firmware_version[2] = 0;
    c.report_period_ms = 20;
    c.deadman_ms = 300;
    c.heartbeat_period_ms = 200;
    c.error_interval_ms = 1000;
    c.wheels = default_wheel_config();
    return c;
}

Firmware::Firmware(Board& board, const FirmwareConfig& config)
    : board_(board),
      config_(config),
      wheels_(config.wheels),
      tx_seq_(0),
      need_delimiter_(false),
      have_rx_seq_(false),
      rx_seq_(0),
      streaming_(false),
      cmd_valid_(false),
      cmd_seq_(0),
      armed_(false),
      tripped_(false),
      last_cmd_ms_(0),
      next_report_ms_(0),
      next_heartbeat_ms_(0) {
    memset(&count_, 0, sizeof count_);
    memset(pending_, 0, sizeof pending_);
    memset(last_error_ms_, 0, sizeof last_error_ms_);
    memset(error_sent_, 0, sizeof error_sent_);
    board_.set_motors(0, 0);  // boot with the motors stopped and the deadman disarmed
}

uint8_t Firmware::flags() const {
    return static_cast<uint8_t>((tripped_ ? kFlagWatchdog : 0) | (cmd_valid_ ? kFlagCmdValid : 0));
}

void Firmware::receive(const uint8_t* data, size_t len, uint32_t now_ms) {
    for (size_t i = 0; i < len; i++) {
        switch (rx_.feed(data[i])) {
            case Receiver::kFrame:
                handle(rx_.payload(), rx_.payload_len(), now_ms);
                break;
            case Receiver::kMalformed:
                count_.malformed++;
                reject(kRejectFrame);
                break;
            case Receiver::kBadCrc:
                count_.crc_errors++;
                reject(kRejectFrame);
                break;
            case Receiver::kNothing:
                break;
        }
    }
}

void Firmware::handle(const uint8_t* payload, size_t len, uint32_t now_ms) {
    const uint8_t version = payload[0];
    const uint8_t type = payload[1];
    const uint16_t seq = get_u16(payload + 2);
    const uint8_t* body = payload + kHeaderSize;
    const size_t n = len - kHeaderSize;
    const bool ours = version == config_.protocol_version;
    if (type == msg::kHello) {  // HELLO keeps its layout in every version: always answered
        if (n != body::kHello) {
            count_.bad_length++;
            reject(kRejectLength);
            return;
        }
        count_.hellos++;
        uint8_t reply[body::kHelloReply];
        put_hello_reply(reply, config_.protocol_version, config_.firmware_version, seq);
        send(msg::kHelloReply, reply, sizeof reply);
        if (ours) {  // a session starts: a new gap baseline, the old session's commands forgotten
            count_.frames_rx++;
            have_rx_seq_ = true;
            rx_seq_ = seq;
            cmd_valid_ = false;
            cmd_seq_ = 0;
            if (!streaming_) {
                streaming_ = true;
                next_report_ms_ = now_ms;
            }
        }
        return;
    }
    if (!ours) {  // another version's header may mean something else: not even its seq is used
        count_.bad_version++;
        reject(kRejectVersion);
        return;
    }
    count_.frames_rx++;
    if (have_rx_seq_) {
        uint16_t gap = static_cast<uint16_t>(seq - rx_seq_ - 1);
        if (gap < 0x8000) count_.frames_lost += gap;  // a larger one is a restarted host, not loss
    }
    have_rx_seq_ = true;
    rx_seq_ = seq;
    switch (type) {
        case msg::kWheels:
            if (n != body::kWheels) break;
            if (!streaming_) {
                count_.ignored++;
            } else {
                apply_wheels(get_i16(body), get_i16(body + 2), seq, now_ms);
            }
            return;
        case msg::kHeartbeat:
            if (n != body::kHeartbeat) break;
            if (!streaming_) {
                count_.ignored++;
            } else {
                last_cmd_ms_ = now_ms;  // restarts the deadman's timer; moves nothing
            }
            return;
        case msg::kError:  // from the host: informational
            if (n < 1 || n > 1 + kMaxErrorText) break;
            return;
        default:
            count_.unknown_type++;
            reject(kRejectType);
            return;
    }
    count_.bad_length++;
    reject(kRejectLength);
}

void Firmware::apply_wheels(int16_t left, int16_t right, uint16_t seq, uint32_t now_ms) {
    cmd_seq_ = seq;
    cmd_valid_ = true;
    tripped_ = false;
    last_cmd_ms_ = now_ms;
    count_.wheels_applied++;
    count_.wheel_changes++;
    if (left == 0 && right == 0) {  // nothing to guard: a stopped robot never trips the deadman
        armed_ = false;
        stop_motors();
        return;
    }
    armed_ = true;
    wheels_.command(left, right);
}

void Firmware::stop_motors() {
    wheels_.stop();
    board_.set_motors(0, 0);
}

void Firmware::tick(uint32_t now_ms) {
    if (armed_ && now_ms - last_cmd_ms_ >= config_.deadman_ms) {
        stop_motors();
        armed_ = false;
        tripped_ = true;
        count_.watchdog_trips++;
        count_.wheel_changes++;
        char text[kMaxErrorText + 1];
        char* p = put_text(text, "no command for ");
        p = put_decimal(p, config_.deadman_ms);
        p = put_text(p, " ms: motors stopped");
        *p = 0;
        send_error(err::kWatchdog, text);
    }
    uint8_t code = 0;
    char text[kMaxErrorText + 1];
    text[0] = 0;
    if (board_.poll_fault(code, text, sizeof text)) {
        text[kMaxErrorText] = 0;
        send_error(code, text);
    }
    int32_t left, right;
    board_.read_encoders(left, right);
    int16_t duty[2];
    if (wheels_.update(now_ms, left, right, duty)) board_.set_motors(duty[0], duty[1]);
    if (streaming_) {
        if (reached(now_ms, next_report_ms_)) {
            report(now_ms);
            next_report_ms_ += config_.report_period_ms;
            if (reached(now_ms, next_report_ms_)) next_report_ms_ = now_ms + config_.report_period_ms;
        }
    } else if (reached(now_ms, next_heartbeat_ms_)) {
        send(msg::kHeartbeat, 0, 0);
        next_heartbeat_ms_ = now_ms + config_.heartbeat_period_ms;
    }
    flush_rejections(now_ms);
}

void Firmware::report(uint32_t now_ms) {
    Sensors s;
    board_.read_sensors(s);
    SensorReport r;
    r.time_ms = now_ms;
    r.cmd_seq = cmd_valid_ ? cmd_seq_ : 0;
    r.flags = flags();
    memcpy(r.floor, s.floor, sizeof r.floor);
    board_.read_encoders(r.encoder_left, r.encoder_right);
    for (int i = 0; i < kRabSensors; i++) {
        r.rab[i] = s.rab[i];
        if (r.rab[i].kind > kRabRobot) r.rab[i].kind = kRabNone;  // never send what the host must drop
    }
    uint8_t body[body::kSensor];
    put_sensor(body, r);
    send(msg::kSensor, body, sizeof body);
}

void Firmware::send(uint8_t type, const uint8_t* body, size_t len) {
    uint8_t frame[kMaxFrame + 1];
    size_t off = need_delimiter_ ? 1 : 0;
    frame[0] = 0;
    Header h = {config_.protocol_version, type, tx_seq_};
    tx_seq_ = static_cast<uint16_t>(tx_seq_ + 1);  // consumed even if the frame is dropped: the host sees the loss
    size_t n = encode_frame(h, body, len, frame + off);
    if (n == 0) return;
    n += off;
    if (board_.tx_space() < n) {  // never wait for the host: drop the whole frame
        count_.tx_dropped++;
        return;
    }
    size_t written = board_.write(frame, n);
    if (written == n) {
        need_delimiter_ = false;
        count_.frames_tx++;
    } else {
        count_.tx_dropped++;
        if (written > 0) need_delimiter_ = true;  // a fragment went out: the next frame ends it first
    }
}

void Firmware::send_error(uint8_t code, const char* text) {
    uint8_t body[1 + kMaxErrorText];
    send(msg::kError, body, put_error(body, code, text));
}

void Firmware::reject(int which) { pending_[which]++; }

void Firmware::flush_rejections(uint32_t now_ms) {
    for (int i = 0; i < 4; i++) {
        if (!pending_[i]) continue;
        if (error_sent_[i] && now_ms - last_error_ms_[i] < config_.error_interval_ms) continue;
        char text[kMaxErrorText + 1];
        char* p = put_decimal(text, pending_[i]);
        p = put_text(p, pending_[i] == 1 ? " frame rejected" : " frames rejected");
        *p = 0;
        send_error(kRejectCodes[i], text);
        pending_[i] = 0;
        last_error_ms_[i] = now_ms;
        error_sent_[i] = true;
    }
}

}  // namespace kobot
