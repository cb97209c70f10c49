#include "sim_board.h"

#include <errno.h>
#include <math.h>
#include <string.h>
#include <unistd.h>

#include "wheels.h"

SimBoard::SimBoard() : mm_per_tick(kobot::default_wheel_config().mm_per_tick) {
    memset(&sensors, 0, sizeof sensors);
}

size_t SimBoard::tx_space() {
    // A pty cannot say how much room it has; write() reports short writes instead.
    return static_cast<size_t>(-1);
}

size_t SimBoard::write(const uint8_t* data, size_t len) {
    if (silent || fd < 0) return len;  // gone to nowhere, as on a cut wire or an unplugged cable
    ssize_t n = ::write(fd, data, len);
    if (n < 0) return 0;  // EAGAIN: nobody reads the port; the core drops the frame
    return static_cast<size_t>(n);
}

void SimBoard::read_encoders(int32_t& left, int32_t& right) {
    if (external) {
        left = external_counts[0];
        right = external_counts[1];
        return;
    }
    // cumulative counts wrap at int32 like a real counter
    left = static_cast<int32_t>(static_cast<uint32_t>(static_cast<int64_t>(floor(position_mm_[0] / mm_per_tick))));
    right = static_cast<int32_t>(static_cast<uint32_t>(static_cast<int64_t>(floor(position_mm_[1] / mm_per_tick))));
}

void SimBoard::set_motors(int16_t left, int16_t right) {
    duty[0] = left;
    duty[1] = right;
}

bool SimBoard::poll_fault(uint8_t& code, char* text, size_t cap) {
    if (faults_.empty() || cap == 0) return false;
    code = faults_.front().code;
    strncpy(text, faults_.front().text.c_str(), cap - 1);
    text[cap - 1] = 0;
    faults_.erase(faults_.begin());
    return true;
}

void SimBoard::advance(double dt) {
    if (dt <= 0) return;
    double a = 1.0 - exp(-dt / tau_s);
    for (int i = 0; i < 2; i++) {
        double goal = duty[i] / static_cast<double>(kobot::kDutyMax) * free_speed_mm_s[i];
        speed_mm_s[i] += (goal - speed_mm_s[i]) * a;
        position_mm_[i] += speed_mm_s[i] * dt;
    }
}

void SimBoard::reset_counts() {
    position_mm_[0] = position_mm_[1] = 0;
    speed_mm_s[0] = speed_mm_s[1] = 0;
}
