// Unit tests of the portable core, built with -fsanitize=address,undefined and run by ctest.
// The example frames are read from docs/mcu-protocol.md (KOBOT_DOC), so doc and firmware agree.
#include <math.h>
#include <stdint.h>
#include <string.h>

#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "check.h"
#include "kobot_core.h"

using namespace kobot;
typedef std::vector<uint8_t> Bytes;

namespace {

Bytes hex(const std::string& text) {
    Bytes out;
    std::istringstream in(text);
    std::string b;
    while (in >> b) out.push_back(static_cast<uint8_t>(strtoul(b.c_str(), nullptr, 16)));
    return out;
}

uint64_t rng_state = 0x9E3779B97F4A7C15ull;
uint32_t rnd() {  // xorshift64*: reproducible and free of any library
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return static_cast<uint32_t>((rng_state * 2685821657736338717ull) >> 32);
}

Bytes frame(uint8_t version, uint8_t type, uint16_t seq, const Bytes& body) {
    uint8_t out[kMaxFrame];
    Header h = {version, type, seq};
    size_t n = encode_frame(h, body.data(), body.size(), out);
    return Bytes(out, out + n);
}

Bytes wheels_body(int16_t l, int16_t r) {
    Bytes b(4);
    put_u16(&b[0], static_cast<uint16_t>(l));
    put_u16(&b[2], static_cast<uint16_t>(r));
    return b;
}

const Bytes kHelloBody = {1, 0, 1, 0};

struct Decoded {
    uint8_t version, type;
    uint16_t seq;
    Bytes body;
};

// A board that records what the core does; the host reads its frames back.
class TestBoard : public Board {
  public:
    size_t space = 100000;      // tx_space()
    size_t accept = 100000;     // how many bytes write() takes per call
    Bytes wire;                 // everything written
    int16_t motors[2] = {0, 0};
    int motor_calls = 0;
    int32_t counts[2] = {0, 0};
    Sensors sensors;
    std::vector<std::pair<uint8_t, std::string> > faults;

    TestBoard() { memset(&sensors, 0, sizeof sensors); }
    size_t tx_space() override { return space; }
    size_t write(const uint8_t* data, size_t len) override {
        size_t n = len < accept ? len : accept;
        wire.insert(wire.end(), data, data + n);
        return n;
    }
    void read_sensors(Sensors& out) override { out = sensors; }
    void read_encoders(int32_t& l, int32_t& r) override {
        l = counts[0];
        r = counts[1];
    }
    void set_motors(int16_t l, int16_t r) override {
        motors[0] = l;
        motors[1] = r;
        motor_calls++;
    }
    bool poll_fault(uint8_t& code, char* text, size_t cap) override {
        if (faults.empty()) return false;
        code = faults[0].first;
        strncpy(text, faults[0].second.c_str(), cap - 1);
        text[cap - 1] = 0;
        faults.erase(faults.begin());
        return true;
    }

    // The frames written so far (and forgets them).
    std::vector<Decoded> take() {
        std::vector<Decoded> out;
        Receiver rx;
        for (uint8_t b : wire) {
            if (rx.feed(b) == Receiver::kFrame) {
                const uint8_t* p = rx.payload();
                Decoded d = {p[0], p[1], get_u16(p + 2), Bytes(p + 4, p + rx.payload_len())};
                out.push_back(d);
            }
        }
        wire.clear();
        return out;
    }
};

int count_type(const std::vector<Decoded>& frames, uint8_t type) {
    int n = 0;
    for (const Decoded& d : frames) n += d.type == type;
    return n;
}

const Decoded* last_of(const std::vector<Decoded>& frames, uint8_t type) {
    for (size_t i = frames.size(); i-- > 0;) {
        if (frames[i].type == type) return &frames[i];
    }
    return nullptr;
}

void feed(Firmware& fw, const Bytes& bytes, uint32_t now) { fw.receive(bytes.data(), bytes.size(), now); }

// Runs the core from t0 to t1 (inclusive), one tick per millisecond.
void run(Firmware& fw, uint32_t t0, uint32_t t1) {
    for (uint32_t t = t0; t <= t1; t++) fw.tick(t);
}

struct Rig {
    TestBoard board;
    Firmware fw;
    uint16_t seq = 0;
    Rig() : fw(board, default_config()) {}
    void send(uint8_t type, const Bytes& body, uint32_t now, uint8_t version = 1) {
        feed(fw, frame(version, type, seq++, body), now);
    }
    void hello(uint32_t now) { send(msg::kHello, kHelloBody, now); }
};

}  // namespace

TEST(crc_has_the_check_value_and_continues) {
    const uint8_t* digits = reinterpret_cast<const uint8_t*>("123456789");
    CHECK_EQ(crc16(digits, 9), 0x29B1);
    CHECK_EQ(crc16(digits, 0), 0xFFFF);
    CHECK_EQ(crc16(digits + 5, 4, crc16(digits, 5)), 0x29B1);
}

// The wire is packed (docs/mcu-protocol.md section 4): a SENSOR body has its floor values at
// offset 7, its encoders at 15, each range at 24 + 3 k, so its fields sit at odd addresses. The
// core reads and writes every multi-byte field a byte at a time, never through a wider pointer,
// which an AVR forgives but an ARM Cortex-M0 faults on. Here at every offset of a buffer, and
// whole frames built at, encoded into and fed to the core from odd addresses; a load or store
// through a misaligned pointer would abort this test (UBSan's alignment check, on any machine).
TEST(fields_and_frames_work_at_any_address) {
    alignas(8) uint8_t buf[8 + body::kSensor + 1 + kMaxFrame + 8];
    for (size_t off = 0; off < 8; off++) {
        uint8_t* p = buf + off;
        put_u32(p, 0x89ABCDEFu);
        CHECK(p[0] == 0xEF && p[1] == 0xCD && p[2] == 0xAB && p[3] == 0x89);
        CHECK_EQ(get_u16(p + 1), 0xABCD);
        CHECK_EQ(get_i16(p + 2), -30293);  // 0x89AB
        put_u16(p + 1, 0x0102);
        CHECK(p[0] == 0xEF && p[1] == 0x02 && p[2] == 0x01 && p[3] == 0x89);
    }
    SensorReport r;
    memset(&r, 0, sizeof r);
    r.time_ms = 0x01020304u;
    r.cmd_seq = 0xBEEF;
    r.floor[1] = 1023;
    r.encoder_right = -2;
    r.rab[7].kind = kRabRobot;
    r.rab[7].range_mm = 0x1234;
    uint8_t* body = buf + 1;
    size_t n = put_sensor(body, r);
    CHECK_EQ(n, body::kSensor);
    CHECK_EQ(get_u16(body + 2), 0x0102);
    CHECK_EQ(get_u16(body + 4), 0xBEEF);
    CHECK_EQ(get_u16(body + 9), 1023);
    CHECK(get_u16(body + 19) == 0xFFFE && get_u16(body + 21) == 0xFFFF);
    CHECK(body[23 + 3 * 7] == kRabRobot && get_u16(body + 24 + 3 * 7) == 0x1234);
    uint8_t* out = body + n + 1;  // buf + 49: odd again
    Header h = {1, msg::kSensor, 0x0305};
    size_t len = encode_frame(h, body, n, out);
    CHECK_EQ(len, 1 + 4 + body::kSensor + 2 + 1);  // one COBS overhead byte, the 0x00 delimiter
    Receiver rx;
    Receiver::Result last = Receiver::kNothing;
    for (size_t i = 0; i < len; i++) last = rx.feed(out[i]);
    CHECK(last == Receiver::kFrame && rx.payload_len() == 4 + body::kSensor);
    if (last == Receiver::kFrame) {
        CHECK_EQ(get_u16(rx.payload() + 2), 0x0305);
        CHECK(memcmp(rx.payload() + 4, body, n) == 0);
    }
    // a HELLO and a WHEELS from an odd address: the reply echoes the HELLO's seq, and the next
    // SENSOR report names the WHEELS as the command it applied
    Rig rig;
    Bytes hello = frame(1, msg::kHello, 0x0203, kHelloBody);
    Bytes wheels = frame(1, msg::kWheels, 0x0204, wheels_body(-300, 300));
    Bytes stream(1, 0);  // stream[1] is odd: a vector's storage is aligned for any type
    stream.insert(stream.end(), hello.begin(), hello.end());
    stream.insert(stream.end(), wheels.begin(), wheels.end());
    rig.fw.receive(stream.data() + 1, stream.size() - 1, 0);
    run(rig.fw, 0, 20);
    std::vector<Decoded> frames = rig.board.take();
    const Decoded* reply = last_of(frames, msg::kHelloReply);
    const Decoded* s = last_of(frames, msg::kSensor);
    CHECK(reply && get_u16(&reply->body[4]) == 0x0203);
    CHECK(s && get_u16(&s->body[4]) == 0x0204 && (s->body[6] & kFlagCmdValid));
    CHECK(rig.fw.target(0) == -140 && rig.fw.target(1) == 140);  // the default limit, 140 mm/s
}

TEST(cobs_reference_vectors) {
    struct V {
        Bytes raw, enc;
    } vectors[] = {
        {{0x00}, {0x01, 0x01}},
        {{0x00, 0x00}, {0x01, 0x01, 0x01}},
        {{0x11, 0x22, 0x00, 0x33}, {0x03, 0x11, 0x22, 0x02, 0x33}},
        {{0x11, 0x22, 0x33, 0x44}, {0x05, 0x11, 0x22, 0x33, 0x44}},
        {{0x11, 0x00, 0x00, 0x00}, {0x02, 0x11, 0x01, 0x01, 0x01}},
    };
    for (const V& v : vectors) {
        uint8_t out[16];
        size_t n = cobs_encode(v.raw.data(), v.raw.size(), out, sizeof out);
        CHECK(Bytes(out, out + n) == v.enc);
        int m = cobs_decode(v.enc.data(), v.enc.size(), out, sizeof out);
        CHECK(m >= 0 && Bytes(out, out + m) == v.raw);
    }
}

TEST(cobs_round_trips_any_payload_and_refuses_what_does_not_fit) {
    for (int k = 0; k < 2000; k++) {
        Bytes raw(rnd() % 600);
        for (uint8_t& b : raw) b = (rnd() % 4 == 0) ? 0 : static_cast<uint8_t>(rnd());
        uint8_t enc[700], dec[700];
        size_t n = cobs_encode(raw.data(), raw.size(), enc, sizeof enc);
        CHECK(n > 0 && memchr(enc, 0, n) == nullptr);
        int m = cobs_decode(enc, n, dec, sizeof dec);
        CHECK(m == static_cast<int>(raw.size()) && (raw.empty() || memcmp(dec, raw.data(), raw.size()) == 0));
        if (n > 1) CHECK_EQ(cobs_encode(raw.data(), raw.size(), enc, n - 1), 0);  // one byte short
        if (!raw.empty()) CHECK_EQ(cobs_decode(enc, n, dec, raw.size() - 1), -1);
    }
}

TEST(the_example_frames_of_the_wire_spec_are_exact) {
    std::ifstream doc(KOBOT_DOC);
    CHECK(doc.good());
    std::vector<Bytes> documented;
    std::string line;
    while (std::getline(doc, line)) {
        if (line.compare(0, 7, "frame: ") == 0) documented.push_back(hex(line.substr(7)));
    }
    CHECK_EQ(documented.size(), 6);
    if (documented.size() != 6) return;
    // HELLO seq 0 from host 0.1.0; HELLO_REPLY seq 0 from firmware 1.0.0 to HELLO 0
    const uint8_t fw100[3] = {1, 0, 0};
    uint8_t reply[body::kHelloReply];
    put_hello_reply(reply, 1, fw100, 0);
    // SENSOR seq 301
    SensorReport r;
    memset(&r, 0, sizeof r);
    r.time_ms = 123456;
    r.cmd_seq = 42;
    r.flags = kFlagCmdValid;
    uint16_t floor[4] = {512, 498, 20, 1023};
    memcpy(r.floor, floor, sizeof floor);
    r.encoder_left = 1000;
    r.encoder_right = -1000;
    r.rab[0].kind = kRabRobot;
    r.rab[0].range_mm = 85;
    r.rab[1].kind = kRabObstacle;
    r.rab[1].range_mm = 150;
    uint8_t sensor[body::kSensor];
    put_sensor(sensor, r);
    uint8_t error[1 + kMaxErrorText];
    size_t error_len = put_error(error, err::kWatchdog, "watchdog");
    struct Example {
        uint8_t type;
        uint16_t seq;
        Bytes body;
    } expected[6] = {
        {msg::kHello, 0, kHelloBody},
        {msg::kHelloReply, 0, Bytes(reply, reply + sizeof reply)},
        {msg::kSensor, 301, Bytes(sensor, sensor + sizeof sensor)},
        {msg::kWheels, 42, wheels_body(100, -100)},
        {msg::kHeartbeat, 43, Bytes()},
        {msg::kError, 302, Bytes(error, error + error_len)},
    };
    for (int i = 0; i < 6; i++) {
        CHECK(frame(1, expected[i].type, expected[i].seq, expected[i].body) == documented[i]);
        Receiver rx;
        int frames = 0;
        for (size_t k = 0; k < documented[i].size(); k++) {
            if (rx.feed(documented[i][k]) == Receiver::kFrame) {
                frames++;
                CHECK_EQ(k, documented[i].size() - 1);
                Bytes payload(rx.payload(), rx.payload() + rx.payload_len());
                Bytes want = {1, expected[i].type, static_cast<uint8_t>(expected[i].seq),
                              static_cast<uint8_t>(expected[i].seq >> 8)};
                want.insert(want.end(), expected[i].body.begin(), expected[i].body.end());
                CHECK(payload == want);
            }
        }
        CHECK_EQ(frames, 1);
    }
    // the WHEELS example spelled out: CRC 0x7B44 sent low byte first
    Bytes payload = hex("01 20 2a 00 64 00 9c ff");
    CHECK_EQ(crc16(payload.data(), payload.size()), 0x7B44);
}

TEST(every_single_byte_corruption_is_rejected) {
    SensorReport r;
    memset(&r, 0, sizeof r);
    r.time_ms = 0xFFFFFFFF;
    r.cmd_seq = 0xFFFF;
    r.flags = 3;
    r.floor[1] = 1023;
    r.encoder_left = INT32_MIN;
    r.encoder_right = INT32_MAX;
    r.rab[0].kind = kRabRobot;
    r.rab[0].range_mm = 120;
    uint8_t sensor[body::kSensor];
    put_sensor(sensor, r);
    Bytes good[2] = {frame(1, msg::kSensor, 0x1234, Bytes(sensor, sensor + sizeof sensor)),
                     frame(1, msg::kWheels, 0x1234, wheels_body(100, -100))};
    for (const Bytes& g : good) {
        long rejected = 0;
        for (size_t i = 0; i + 1 < g.size(); i++) {
            for (int v = 0; v < 256; v++) {
                if (v == g[i]) continue;
                Bytes bad = g;
                bad[i] = static_cast<uint8_t>(v);
                Receiver rx;
                int frames = 0, errors = 0;
                for (uint8_t b : bad) {
                    Receiver::Result res = rx.feed(b);
                    frames += res == Receiver::kFrame;
                    errors += res == Receiver::kMalformed || res == Receiver::kBadCrc;
                }
                CHECK(frames == 0 && errors >= 1);
                rejected += frames == 0;
            }
        }
        CHECK_EQ(rejected, static_cast<long>(g.size() - 1) * 255);
    }
    // ... and a corrupted WHEELS never moves the motors of a running session
    Bytes wheels = frame(1, msg::kWheels, 7, wheels_body(100, 100));
    for (size_t i = 0; i + 1 < wheels.size(); i++) {
        for (int v = 0; v < 256; v += 7) {
            if (v == wheels[i]) continue;
            Rig rig;
            rig.hello(0);
            Bytes bad = wheels;
            bad[i] = static_cast<uint8_t>(v);
            feed(rig.fw, bad, 1);
            run(rig.fw, 1, 30);
            CHECK(rig.fw.target(0) == 0 && rig.board.motors[0] == 0 && !rig.fw.armed());
        }
    }
}

TEST(a_random_byte_stream_never_crashes_the_decoder) {
    Receiver rx;
    long frames = 0;
    for (long i = 0; i < 4L * 1024 * 1024; i++) {
        uint8_t b = (rnd() % 16 == 0) ? 0 : static_cast<uint8_t>(rnd());
        if (rx.feed(b) == Receiver::kFrame) {
            frames++;
            CHECK(rx.payload_len() >= kHeaderSize && rx.payload_len() <= kMaxPayload - kCrcSize);
        }
    }
    CHECK(frames < 100);  // a CRC match by chance is rare; most such chunks are not even COBS
    // the whole core too: garbage, then valid frames of every type and length, then it still works
    Rig rig;
    for (uint32_t t = 0; t < 3000; t++) {
        Bytes junk(rnd() % 80);
        for (uint8_t& b : junk) b = (rnd() % 8 == 0) ? 0 : static_cast<uint8_t>(rnd());
        feed(rig.fw, junk, t);
        Bytes body(rnd() % 50);
        for (uint8_t& b : body) b = static_cast<uint8_t>(rnd());
        uint8_t type = (rnd() % 2) ? static_cast<uint8_t>(rnd()) : msg::kWheels;
        if (type != msg::kHello) feed(rig.fw, frame(static_cast<uint8_t>(1 + rnd() % 2), type, 0, body), t);
        rig.fw.tick(t);
        CHECK(rig.fw.target(0) >= -140 && rig.fw.target(0) <= 140);
    }
    rig.board.take();
    rig.hello(3001);
    rig.fw.tick(3001);
    std::vector<Decoded> out = rig.board.take();
    CHECK(count_type(out, msg::kHelloReply) == 1);
}

TEST(handshake_answers_every_hello_and_starts_the_stream) {
    Rig rig;
    rig.seq = 77;
    rig.hello(5);
    run(rig.fw, 5, 104);
    std::vector<Decoded> out = rig.board.take();
    const Decoded* reply = last_of(out, msg::kHelloReply);
    CHECK(reply && reply->version == 1 && reply->body == Bytes({1, 1, 0, 0, 77, 0}));
    CHECK_EQ(count_type(out, msg::kSensor), 5);  // at 5, 25, ..., 85 ms
    rig.hello(200);  // a second HELLO: answered, the stream goes on, nothing else changes
    run(rig.fw, 105, 204);
    out = rig.board.take();
    CHECK_EQ(count_type(out, msg::kHelloReply), 1);
    CHECK_EQ(count_type(out, msg::kSensor), 5);
}

TEST(heartbeats_before_the_first_hello_only) {
    Rig rig;
    run(rig.fw, 0, 999);
    std::vector<Decoded> out = rig.board.take();
    CHECK_EQ(count_type(out, msg::kHeartbeat), 5);  // 0, 200, ..., 800 ms
    CHECK_EQ(count_type(out, msg::kSensor), 0);
    rig.hello(1000);
    run(rig.fw, 1000, 1999);
    out = rig.board.take();
    CHECK_EQ(count_type(out, msg::kHeartbeat), 0);
    CHECK_EQ(count_type(out, msg::kSensor), 50);
}

TEST(a_hello_in_another_version_is_answered_in_ours_and_starts_nothing) {
    Rig rig;
    rig.send(msg::kHello, Bytes({2, 0, 1, 0}), 0, 2);
    run(rig.fw, 0, 100);
    std::vector<Decoded> out = rig.board.take();
    const Decoded* reply = last_of(out, msg::kHelloReply);
    CHECK(reply && reply->version == 1 && reply->body[0] == 1);
    CHECK(!rig.fw.streaming() && count_type(out, msg::kSensor) == 0);
    rig.send(msg::kWheels, wheels_body(50, 50), 101, 2);  // other frames of that version are dropped
    CHECK(rig.fw.target(0) == 0 && rig.fw.counters().bad_version == 1);
}

TEST(wheels_before_the_first_hello_are_ignored) {
    Rig rig;
    rig.send(msg::kWheels, wheels_body(100, 100), 0);
    run(rig.fw, 0, 50);
    CHECK(rig.fw.target(0) == 0 && !rig.fw.armed() && rig.fw.counters().ignored == 1);
    rig.hello(51);
    rig.send(msg::kWheels, wheels_body(100, 100), 52);
    CHECK(rig.fw.target(0) == 100 && rig.fw.armed());
}

TEST(the_deadman_trips_at_300_ms_after_the_last_command) {
    Rig rig;
    rig.hello(0);
    rig.send(msg::kWheels, wheels_body(100, 120), 1000);
    CHECK(rig.fw.target(0) == 100 && rig.fw.target(1) == 120);
    run(rig.fw, 1000, 1199);
    rig.send(msg::kHeartbeat, Bytes(), 1200);  // restarts the timer
    run(rig.fw, 1200, 1499);
    CHECK(rig.fw.armed() && rig.fw.target(0) == 100 && rig.fw.counters().watchdog_trips == 0);
    rig.board.take();
    rig.fw.tick(1500);  // 300 ms after the heartbeat: >= 300 trips
    CHECK(!rig.fw.armed() && rig.fw.target(0) == 0 && rig.board.motors[0] == 0 && rig.board.motors[1] == 0);
    run(rig.fw, 1501, 1600);
    std::vector<Decoded> out = rig.board.take();
    CHECK_EQ(rig.fw.counters().watchdog_trips, 1);
    const Decoded* error = last_of(out, msg::kError);
    CHECK(error && error->body[0] == err::kWatchdog &&
          std::string(error->body.begin() + 1, error->body.end()) == "no command for 300 ms: motors stopped");
    CHECK_EQ(count_type(out, msg::kError), 1);
    CHECK(last_of(out, msg::kSensor)->body[6] & kFlagWatchdog);
    rig.send(msg::kHeartbeat, Bytes(), 1601);  // neither restarts the motors nor clears the flag
    run(rig.fw, 1601, 1650);
    out = rig.board.take();
    CHECK(rig.fw.target(0) == 0 && (last_of(out, msg::kSensor)->body[6] & kFlagWatchdog));
    rig.send(msg::kWheels, wheels_body(50, 50), 1651);  // a WHEELS does both
    run(rig.fw, 1651, 1700);
    out = rig.board.take();
    CHECK(rig.fw.target(0) == 50 && !(last_of(out, msg::kSensor)->body[6] & kFlagWatchdog));
}

TEST(a_stopped_robot_never_trips_the_deadman) {
    Rig rig;
    rig.hello(0);
    rig.send(msg::kWheels, wheels_body(80, 80), 10);
    rig.send(msg::kWheels, wheels_body(0, 0), 100);  // a host's last words before it exits
    run(rig.fw, 10, 3000);
    std::vector<Decoded> out = rig.board.take();
    CHECK(!rig.fw.armed() && rig.fw.counters().watchdog_trips == 0 && count_type(out, msg::kError) == 0);
    CHECK(!(last_of(out, msg::kSensor)->body[6] & kFlagWatchdog));
}

TEST(sequence_gaps_count_every_valid_frame_and_hello_resets_the_baseline) {
    Rig rig;
    rig.seq = 40000;
    rig.hello(0);                                            // 40000
    rig.send(msg::kHeartbeat, Bytes(), 1);                   // 40001
    rig.send(0x55, Bytes({1, 2}), 2);                        // 40002: unknown type, seq still counts
    rig.send(msg::kWheels, Bytes({1, 2, 3}), 3);             // 40003: bad length, seq still counts
    rig.send(msg::kHeartbeat, Bytes(), 4);                   // 40004
    CHECK_EQ(rig.fw.counters().frames_lost, 0);
    rig.seq++;                                               // 40005 lost
    rig.send(msg::kHeartbeat, Bytes(), 5);                   // 40006
    CHECK_EQ(rig.fw.counters().frames_lost, 1);
    rig.seq = 0;                                             // a restarted host
    rig.hello(6);
    rig.send(msg::kHeartbeat, Bytes(), 7);
    CHECK_EQ(rig.fw.counters().frames_lost, 1);
    rig.seq = 0;  // a step backwards (a host restarted without a HELLO) is not loss
    rig.send(msg::kHeartbeat, Bytes(), 8);
    CHECK_EQ(rig.fw.counters().frames_lost, 1);
    rig.seq = 65534;
    rig.hello(9);
    for (int i = 0; i < 3; i++) rig.send(msg::kHeartbeat, Bytes(), 10);  // 65535, 0, 1: the wrap is a step
    CHECK_EQ(rig.fw.counters().frames_lost, 1);
    rig.send(msg::kHeartbeat, Bytes(), 11, 2);  // another version: not even its seq is used
    rig.seq--;
    rig.send(msg::kHeartbeat, Bytes(), 12);
    CHECK_EQ(rig.fw.counters().frames_lost, 1);
    CHECK_EQ(rig.fw.counters().frames_rx, 14);
}

TEST(rejection_errors_are_rate_limited_per_code) {
    Rig rig;
    rig.hello(0);
    run(rig.fw, 0, 10);
    rig.board.take();
    Bytes bad = frame(1, msg::kHeartbeat, 1, Bytes());
    bad[bad.size() - 2] ^= 1;  // a CRC byte: well-formed, bad CRC
    for (int i = 0; i < 10; i++) feed(rig.fw, bad, 11);
    for (int i = 0; i < 3; i++) rig.send(0x66, Bytes(), 11);
    for (int i = 0; i < 2; i++) rig.send(msg::kWheels, Bytes(3), 11);
    run(rig.fw, 11, 500);
    std::vector<Decoded> first = rig.board.take();
    for (int i = 0; i < 5; i++) feed(rig.fw, bad, 600);
    run(rig.fw, 501, 1010);
    CHECK_EQ(count_type(rig.board.take(), msg::kError), 0);  // held back until 1 s after the last BAD_FRAME
    rig.fw.tick(1011);
    std::vector<Decoded> out = first;
    std::vector<Decoded> later = rig.board.take();
    out.insert(out.end(), later.begin(), later.end());
    std::vector<std::string> texts;
    for (const Decoded& d : out) {
        if (d.type == msg::kError) texts.push_back(std::to_string(d.body[0]) + " " + std::string(d.body.begin() + 1, d.body.end()));
    }
    CHECK(texts.size() == 4);
    CHECK(texts.size() == 4 && texts[0] == "1 10 frames rejected" && texts[1] == "2 3 frames rejected" &&
          texts[2] == "3 2 frames rejected" && texts[3] == "1 5 frames rejected");
    CHECK_EQ(rig.fw.counters().crc_errors, 15);
}

TEST(the_core_never_waits_for_a_host_that_does_not_read) {
    Rig rig;
    rig.hello(0);
    rig.send(msg::kWheels, wheels_body(100, 100), 1);
    rig.board.space = 0;  // the host stopped reading: the transmit buffer is full
    run(rig.fw, 1, 400);
    CHECK(rig.fw.counters().tx_dropped >= 15 && rig.fw.counters().watchdog_trips == 1 && rig.fw.target(0) == 0);
    rig.board.take();
    rig.board.space = 100000;
    rig.board.accept = 5;  // a transmitter that takes only part of a frame
    run(rig.fw, 401, 420);  // one SENSOR report
    CHECK_EQ(rig.board.wire.size(), 5);
    rig.board.accept = 100000;
    run(rig.fw, 421, 440);
    CHECK(rig.board.wire.size() > 6 && rig.board.wire[5] == 0);  // the fragment is ended before the next frame
    CHECK_EQ(count_type(rig.board.take(), msg::kSensor), 1);
}

TEST(cmd_seq_is_valid_only_after_a_wheels_of_this_session) {
    Rig rig;
    rig.seq = 65535;
    rig.hello(0);  // seq 65535
    run(rig.fw, 0, 1);
    std::vector<Decoded> out = rig.board.take();
    const Decoded* s = last_of(out, msg::kSensor);
    CHECK(s && get_u16(&s->body[4]) == 0 && (s->body[6] & kFlagCmdValid) == 0);
    rig.send(msg::kWheels, wheels_body(10, 10), 2);  // seq 0 after the wrap: a real command
    run(rig.fw, 2, 30);
    out = rig.board.take();
    s = last_of(out, msg::kSensor);
    CHECK(s && get_u16(&s->body[4]) == 0 && (s->body[6] & kFlagCmdValid));
    rig.hello(31);
    run(rig.fw, 31, 60);
    out = rig.board.take();
    s = last_of(out, msg::kSensor);
    CHECK(s && (s->body[6] & kFlagCmdValid) == 0 && rig.fw.target(0) == 10);  // a HELLO moves nothing
}

TEST(sensor_reports_carry_the_board_values) {
    Rig rig;
    rig.board.sensors.floor[0] = 512;
    rig.board.sensors.floor[3] = 1023;
    rig.board.sensors.rab[2].kind = kRabObstacle;
    rig.board.sensors.rab[2].range_mm = 150;
    rig.board.sensors.rab[5].kind = 9;  // a kind the host would refuse: reported as nothing
    rig.board.sensors.rab[5].range_mm = 10;
    rig.board.counts[0] = -5;
    rig.board.counts[1] = 7;
    rig.hello(0);
    rig.fw.tick(0);
    std::vector<Decoded> out = rig.board.take();
    const Decoded* s = last_of(out, msg::kSensor);
    CHECK(s && s->body.size() == body::kSensor);
    if (!s) return;
    CHECK(get_u16(&s->body[7]) == 512 && get_u16(&s->body[13]) == 1023);
    CHECK(static_cast<int32_t>(get_u16(&s->body[15]) | (get_u16(&s->body[17]) << 16)) == -5);
    CHECK(s->body[23 + 3 * 2] == kRabObstacle && get_u16(&s->body[24 + 3 * 2]) == 150);
    CHECK(s->body[23 + 3 * 5] == kRabNone && get_u16(&s->body[24 + 3 * 5]) == 0);
}

TEST(board_faults_become_errors) {
    Rig rig;
    rig.board.faults.push_back(std::make_pair(err::kSensorFault, std::string("rab board not answering")));
    rig.fw.tick(0);
    std::vector<Decoded> out = rig.board.take();
    const Decoded* e = last_of(out, msg::kError);
    CHECK(e && e->body[0] == err::kSensorFault &&
          std::string(e->body.begin() + 1, e->body.end()) == "rab board not answering");
}

TEST(the_speed_loop_holds_the_commanded_speed) {
    // a motor weaker than the feed-forward assumes, with a 40 ms lag, as in the host build
    WheelConfig c = default_wheel_config();
    WheelController wc(c);
    double speed[2] = {0, 0}, pos[2] = {0, 0}, free_speed[2] = {185, 150};
    int16_t duty[2] = {0, 0};
    wc.command(100, -60);
    for (uint32_t t = 0; t <= 1000; t++) {
        for (int i = 0; i < 2; i++) {
            speed[i] += (duty[i] / 1000.0 * free_speed[i] - speed[i]) * (1 - exp(-0.001 / 0.04));
            pos[i] += speed[i] * 0.001;
        }
        int16_t d[2];
        if (wc.update(t, static_cast<int32_t>(floor(pos[0] / c.mm_per_tick)),
                      static_cast<int32_t>(floor(pos[1] / c.mm_per_tick)), d)) {
            duty[0] = d[0];
            duty[1] = d[1];
        }
    }
    CHECK(fabs(speed[0] - 100) < 3 && fabs(speed[1] + 60) < 3);
    wc.command(500, -500);
    CHECK(wc.target(0) == 140 && wc.target(1) == -140);
    wc.stop();
    CHECK(wc.duty(0) == 0 && wc.duty(1) == 0 && wc.target(0) == 0);
}

int main() { return run_all_tests(); }
