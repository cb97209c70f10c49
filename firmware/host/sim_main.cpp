// kobot-mcu-sim: the firmware core on a pseudo-terminal, against a simulated robot.
//
//   kobot-mcu-sim [--link PATH] [--report-ms N] [--firmware-version A.B.C]
//                 [--protocol-version N] [--max-wheel-mm-s N] [--external-encoders]
//
// The host opens the pty (or the --link symlink to it) as its serial port.  The first line on
// stdout is "pty PATH".  Control lines on stdin (one command per line):
//
//   sensors F0 F1 F2 F3 K0 R0 ... K7 R7   floor counts, then kind and range (mm) of each RAB sensor
//   encoders L R                          external encoder counts (with --external-encoders)
//   silent 0|1                            cut or restore the transmit line
//   inject HEX                            raw bytes to the host
//   drop-wheels N                         the next N WHEELS frames from the host are lost on the wire
//   fault CODE TEXT                       the board reports a fault (ERROR CODE with TEXT)
//   reset                                 the MCU reboots: state, sequence numbers, counts from zero
//   unplug | plug                         close the pty / open a new one ("pty PATH" again)
//   stats                                 print the core's counters and the longest loop pass
//   quit                                  exit (so does end of input)
//
// Events on stdout, T in seconds on CLOCK_MONOTONIC (Python's time.monotonic):
//   wheels T LEFT RIGHT    the wheel speeds applied (every WHEELS, every stop)
//   applied T              a WHEELS frame was applied (followed by its "wheels" line)
//   lost T                 a WHEELS frame lost on the wire (drop-wheels)
//   trip T                 the deadman stopped the motors
//   hello T                a HELLO was answered
//   stats k=v ...          after "stats"; max_pass_us is the longest time between two passes of
//                          the loop so far (the host's scheduling, which a real MCU does not have)
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "kobot_core.h"
#include "sim_board.h"

namespace {

double monotonic() {
    timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

struct Pty {
    int master = -1;
    int slave = -1;  // kept open so that the master survives the host closing its end
    std::string path;
};

bool open_pty(Pty& pty) {
    int m = posix_openpt(O_RDWR | O_NOCTTY);
    if (m < 0 || grantpt(m) != 0 || unlockpt(m) != 0) return false;
    const char* name = ptsname(m);
    if (!name) return false;
    int s = open(name, O_RDWR | O_NOCTTY);
    if (s < 0) return false;
    termios t;
    tcgetattr(s, &t);
    cfmakeraw(&t);  // no echo, no line editing before the host configures the port
    tcsetattr(s, TCSANOW, &t);
    fcntl(m, F_SETFL, fcntl(m, F_GETFL) | O_NONBLOCK);
    pty.master = m;
    pty.slave = s;
    pty.path = name;
    return true;
}

void close_pty(Pty& pty) {
    if (pty.master >= 0) close(pty.master);
    if (pty.slave >= 0) close(pty.slave);
    pty.master = pty.slave = -1;
}

void point_link(const std::string& link, const std::string& target) {
    if (link.empty()) return;
    std::string tmp = link + ".tmp";
    unlink(tmp.c_str());
    if (symlink(target.c_str(), tmp.c_str()) == 0) rename(tmp.c_str(), link.c_str());
}

bool parse_version(const char* text, uint8_t out[3]) {
    unsigned a, b, c;
    if (sscanf(text, "%u.%u.%u", &a, &b, &c) != 3 || a > 255 || b > 255 || c > 255) return false;
    out[0] = static_cast<uint8_t>(a);
    out[1] = static_cast<uint8_t>(b);
    out[2] = static_cast<uint8_t>(c);
    return true;
}

// Holds the host's bytes up to each delimiter so that whole WHEELS frames can be lost.
class Wire {
  public:
    int drop_wheels = 0;
    int lost = 0;  // WHEELS frames dropped so far

    // The bytes to pass on to the core, in order.
    std::vector<uint8_t> pass(const uint8_t* data, size_t len) {
        std::vector<uint8_t> out;
        for (size_t i = 0; i < len; i++) {
            pending_.push_back(data[i]);
            if (data[i] == 0 || pending_.size() > kobot::kMaxFrame) flush(out);
        }
        if (drop_wheels == 0) flush(out);  // nothing to hold back for
        return out;
    }

  private:
    void flush(std::vector<uint8_t>& out) {
        if (drop_wheels > 0 && !pending_.empty() && pending_.back() == 0) {
            uint8_t payload[kobot::kMaxPayload];
            int n = kobot::cobs_decode(pending_.data(), pending_.size() - 1, payload, sizeof payload);
            if (n >= 2 && payload[1] == kobot::msg::kWheels) {
                drop_wheels--;
                lost++;
                pending_.clear();
                return;
            }
        }
        out.insert(out.end(), pending_.begin(), pending_.end());
        pending_.clear();
    }
    std::vector<uint8_t> pending_;
};

void usage() {
    fprintf(stderr,
            "usage: kobot-mcu-sim [--link PATH] [--report-ms N] [--firmware-version A.B.C]\n"
            "                     [--protocol-version N] [--max-wheel-mm-s N] [--external-encoders]\n");
    exit(2);
}

}  // namespace

int main(int argc, char** argv) {
    signal(SIGPIPE, SIG_IGN);
    kobot::FirmwareConfig config = kobot::default_config();
    std::string link;
    bool external = false;
    for (int i = 1; i < argc; i++) {
        std::string a = argv[i];
        const char* v = (i + 1 < argc) ? argv[i + 1] : nullptr;
        if (a == "--external-encoders") {
            external = true;
            continue;
        }
        if (!v) usage();
        i++;
        if (a == "--link") {
            link = v;
        } else if (a == "--report-ms") {
            int ms = atoi(v);
            if (ms < 1 || ms > 100) usage();
            config.report_period_ms = static_cast<uint16_t>(ms);
        } else if (a == "--firmware-version") {
            if (!parse_version(v, config.firmware_version)) usage();
        } else if (a == "--protocol-version") {
            int p = atoi(v);
            if (p < 0 || p > 255) usage();
            config.protocol_version = static_cast<uint8_t>(p);
        } else if (a == "--max-wheel-mm-s") {
            int m = atoi(v);
            if (m < 1 || m > 32767) usage();
            config.wheels.max_mm_s = static_cast<int16_t>(m);
        } else {
            usage();
        }
    }

    Pty pty;
    if (!open_pty(pty)) {
        perror("kobot-mcu-sim: pty");
        return 1;
    }
    point_link(link, pty.path);
    printf("pty %s\n", pty.path.c_str());
    fflush(stdout);

    SimBoard board;
    board.fd = pty.master;
    board.external = external;
    double boot = monotonic();
    std::unique_ptr<kobot::Firmware> fw(new kobot::Firmware(board, config));
    kobot::Counters seen = fw->counters();
    Wire wire;
    int lost_seen = 0;
    std::string line_buf;
    double last = monotonic();
    double max_pass = 0.0;  // the longest time between two passes of the loop
    bool running = true;
    fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);

    while (running) {
        pollfd fds[2] = {{pty.master, POLLIN, 0}, {STDIN_FILENO, POLLIN, 0}};
        int nfds = pty.master >= 0 ? 2 : 1;
        pollfd* p = pty.master >= 0 ? fds : fds + 1;
        poll(p, nfds, 1);
        double now = monotonic();
        if (now - last > max_pass) max_pass = now - last;
        uint32_t now_ms = static_cast<uint32_t>(static_cast<uint64_t>((now - boot) * 1000.0));
        if (pty.master >= 0) {
            uint8_t buf[4096];
            ssize_t n = read(pty.master, buf, sizeof buf);
            if (n > 0) {
                std::vector<uint8_t> bytes = wire.pass(buf, static_cast<size_t>(n));
                if (!bytes.empty()) fw->receive(bytes.data(), bytes.size(), now_ms);
            }
        }
        char in[4096];
        ssize_t k = read(STDIN_FILENO, in, sizeof in);
        if (k == 0) running = false;  // the controlling process went away
        if (k > 0) line_buf.append(in, static_cast<size_t>(k));
        size_t nl;
        while ((nl = line_buf.find('\n')) != std::string::npos) {
            std::istringstream cmd(line_buf.substr(0, nl));
            line_buf.erase(0, nl + 1);
            std::string what;
            cmd >> what;
            if (what == "sensors") {
                kobot::Sensors s;
                for (int i = 0; i < 4; i++) cmd >> s.floor[i];
                for (int i = 0; i < kobot::kRabSensors; i++) {
                    unsigned kind = 0, range = 0;
                    cmd >> kind >> range;
                    s.rab[i].kind = static_cast<uint8_t>(kind);
                    s.rab[i].range_mm = static_cast<uint16_t>(range);
                }
                if (cmd) board.sensors = s;
            } else if (what == "encoders") {
                long long l = 0, r = 0;
                cmd >> l >> r;
                board.external_counts[0] = static_cast<int32_t>(l);
                board.external_counts[1] = static_cast<int32_t>(r);
            } else if (what == "silent") {
                int on = 0;
                cmd >> on;
                board.silent = on != 0;
            } else if (what == "inject") {
                std::string hex;
                cmd >> hex;
                std::vector<uint8_t> bytes;
                for (size_t i = 0; i + 1 < hex.size(); i += 2) {
                    bytes.push_back(static_cast<uint8_t>(strtoul(hex.substr(i, 2).c_str(), nullptr, 16)));
                }
                if (!bytes.empty()) board.write(bytes.data(), bytes.size());
            } else if (what == "drop-wheels") {
                cmd >> wire.drop_wheels;
            } else if (what == "fault") {
                unsigned code = 0;
                cmd >> code;
                std::string text;
                std::getline(cmd >> std::ws, text);
                board.queue_fault(static_cast<uint8_t>(code), text);
            } else if (what == "reset") {
                boot = now;
                now_ms = 0;
                board.reset_counts();
                fw.reset(new kobot::Firmware(board, config));
                seen = fw->counters();
                printf("wheels %.6f 0 0\n", now);
            } else if (what == "unplug") {
                close_pty(pty);
                board.fd = -1;
                if (!link.empty()) unlink(link.c_str());
            } else if (what == "plug") {
                close_pty(pty);
                if (!open_pty(pty)) {
                    perror("kobot-mcu-sim: pty");
                    return 1;
                }
                board.fd = pty.master;
                point_link(link, pty.path);
                printf("pty %s\n", pty.path.c_str());
            } else if (what == "stats") {
                const kobot::Counters& c = fw->counters();
                printf("stats frames_rx=%u crc_errors=%u malformed=%u unknown_type=%u bad_length=%u "
                       "bad_version=%u ignored=%u frames_lost=%u frames_tx=%u tx_dropped=%u "
                       "watchdog_trips=%u hellos=%u max_pass_us=%u\n",
                       c.frames_rx, c.crc_errors, c.malformed, c.unknown_type, c.bad_length, c.bad_version,
                       c.ignored, c.frames_lost, c.frames_tx, c.tx_dropped, c.watchdog_trips, c.hellos,
                       static_cast<unsigned>(max_pass * 1e6));
            } else if (what == "quit") {
                running = false;
            }
        }
        board.advance(now - last);
        last = now;
        fw->tick(now_ms);
        const kobot::Counters& c = fw->counters();
        if (c.hellos != seen.hellos) printf("hello %.6f\n", now);
        for (; lost_seen < wire.lost; lost_seen++) printf("lost %.6f\n", now);
        if (c.watchdog_trips != seen.watchdog_trips) printf("trip %.6f\n", now);
        if (c.wheels_applied != seen.wheels_applied) printf("applied %.6f\n", now);
        if (c.wheel_changes != seen.wheel_changes) printf("wheels %.6f %d %d\n", now, fw->target(0), fw->target(1));
        seen = c;
        fflush(stdout);
    }
    close_pty(pty);
    if (!link.empty()) unlink(link.c_str());
    return 0;
}
