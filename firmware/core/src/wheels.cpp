#include "wheels.h"

namespace kobot {

WheelConfig default_wheel_config() {
    WheelConfig c;
    c.mm_per_tick = 2.0f * 3.14159265f * 19.0f / 1440.0f;
    c.max_mm_s = 140;
    c.period_ms = 20;
    c.duty_per_mm_s = kDutyMax / 200.0f;  // full duty: about 200 mm/s unloaded
    c.kp = 2.0f;
    c.ki = 20.0f;
    c.accel_mm_s2 = 2000.0f;  // 0 to 140 mm/s in 70 ms
    return c;
}

WheelController::WheelController(const WheelConfig& config) : config_(config), last_ms_(0), primed_(false) {
    for (int i = 0; i < 2; i++) {
        wheel_[i].last_count = 0;
        wheel_[i].speed = 0;
    }
    stop();
}

static int16_t clamp16(int32_t v, int16_t limit) {
    if (v > limit) return limit;
    if (v < -limit) return static_cast<int16_t>(-limit);
    return static_cast<int16_t>(v);
}

void WheelController::command(int16_t left_mm_s, int16_t right_mm_s) {
    wheel_[0].target = clamp16(left_mm_s, config_.max_mm_s);
    wheel_[1].target = clamp16(right_mm_s, config_.max_mm_s);
}

void WheelController::stop() {
    for (int i = 0; i < 2; i++) {
        Wheel& w = wheel_[i];
        w.target = 0;
        w.setpoint = 0;
        w.integral = 0;
        w.duty = 0;
    }
}

bool WheelController::update(uint32_t now_ms, int32_t count_left, int32_t count_right, int16_t duty[2]) {
    if (!primed_) {
        primed_ = true;
        last_ms_ = now_ms;
        wheel_[0].last_count = count_left;
        wheel_[1].last_count = count_right;
        return false;
    }
    uint32_t elapsed = now_ms - last_ms_;
    if (elapsed < config_.period_ms) return false;
    last_ms_ = now_ms;
    float dt = static_cast<float>(elapsed) * 0.001f;
    step(wheel_[0], count_left, dt);
    step(wheel_[1], count_right, dt);
    duty[0] = wheel_[0].duty;
    duty[1] = wheel_[1].duty;
    return true;
}

void WheelController::step(Wheel& w, int32_t count, float dt) {
    // counts wrap at int32: the difference modulo 2^32 is the step
    int32_t delta = static_cast<int32_t>(static_cast<uint32_t>(count) - static_cast<uint32_t>(w.last_count));
    w.last_count = count;
    w.speed = static_cast<float>(delta) * config_.mm_per_tick / dt;
    float ramp = config_.accel_mm_s2 * dt;
    float goal = w.target;
    if (config_.accel_mm_s2 <= 0 || (w.setpoint - goal <= ramp && goal - w.setpoint <= ramp)) {
        w.setpoint = goal;
    } else {
        w.setpoint += (goal > w.setpoint) ? ramp : -ramp;
    }
    if (w.target == 0 && w.setpoint == 0) {  // standing still: no duty, no creeping integral
        w.integral = 0;
        w.duty = 0;
        return;
    }
    float error = w.setpoint - w.speed;
    w.integral += config_.ki * error * dt;
    if (w.integral > kDutyMax) w.integral = kDutyMax;
    if (w.integral < -kDutyMax) w.integral = -kDutyMax;
    float u = config_.duty_per_mm_s * w.setpoint + config_.kp * error + w.integral;
    if (u > kDutyMax) u = kDutyMax;
    if (u < -kDutyMax) u = -kDutyMax;
    w.duty = static_cast<int16_t>(u >= 0 ? u + 0.5f : u - 0.5f);
}

}  // namespace kobot
