// The wheel controller: commanded surface speeds (mm/s) to motor duty, with a PI speed loop on
// the encoder counts and a feed-forward term, so the wheels turn at the commanded speed whatever
// the battery, the load or the motor-to-motor spread.
#ifndef KOBOT_WHEELS_H
#define KOBOT_WHEELS_H

#include <stdint.h>

namespace kobot {

const int16_t kDutyMax = 1000;  // duty is in 1/1000 of full PWM, signed: positive drives forward

struct WheelConfig {
    float mm_per_tick;     // wheel circumference / encoder ticks per revolution
    int16_t max_mm_s;      // what the drive can do; commands are clamped to it
    uint16_t period_ms;    // the speed loop's period
    float duty_per_mm_s;   // feed-forward: the duty that holds 1 mm/s at steady state
    float kp;              // duty per mm/s of speed error
    float ki;              // duty per mm/s of speed error per second
    float accel_mm_s2;     // the setpoint ramps to a new target at most this fast (0: at once)
};

// The Kobot's wheels: 19 mm radius, 1440 counts per revolution, 140 mm/s top speed.
WheelConfig default_wheel_config();

class WheelController {
  public:
    explicit WheelController(const WheelConfig& config);

    // A new target for both wheels (clamped to +-max_mm_s).
    void command(int16_t left_mm_s, int16_t right_mm_s);
    // Target zero, duty zero at once, loop state cleared (the deadman, a reset).
    void stop();
    // Runs the loop when a period has passed since the last run; returns true when it ran, with
    // the new duties in duty[0] (left) and duty[1] (right).
    bool update(uint32_t now_ms, int32_t count_left, int32_t count_right, int16_t duty[2]);

    int16_t target(int side) const { return wheel_[side].target; }
    int16_t duty(int side) const { return wheel_[side].duty; }
    // The speed measured over the last period (mm/s).
    float speed(int side) const { return wheel_[side].speed; }

  private:
    struct Wheel {
        int16_t target;
        float setpoint;
        float integral;
        int32_t last_count;
        float speed;
        int16_t duty;
    };
    void step(Wheel& w, int32_t count, float dt);

    WheelConfig config_;
    Wheel wheel_[2];
    uint32_t last_ms_;
    bool primed_;  // last_count holds a real reading
};

}  // namespace kobot

#endif
