// A simulated robot for the host build: the Board the core drives when it runs on a PC.
// Motors are first-order systems (a little weaker than the core's feed-forward assumes, and
// unequal, so the speed loop has work to do) whose integrated motion is the encoder count;
// floor and range-and-bearing values are set from outside (a script or the simulated world),
// and so may the encoder counts be (external encoders: a HIL run reports the world's motion).
#ifndef KOBOT_SIM_BOARD_H
#define KOBOT_SIM_BOARD_H

#include <stddef.h>
#include <stdint.h>

#include <string>
#include <vector>

#include "board.h"

class SimBoard : public kobot::Board {
  public:
    SimBoard();

    size_t tx_space() override;
    size_t write(const uint8_t* data, size_t len) override;
    void read_sensors(kobot::Sensors& out) override { out = sensors; }
    void read_encoders(int32_t& left, int32_t& right) override;
    void set_motors(int16_t left, int16_t right) override;
    bool poll_fault(uint8_t& code, char* text, size_t cap) override;

    // Integrates the motors over dt seconds.
    void advance(double dt);
    // The counts restart at 0, as after a power cycle (external counts are left alone).
    void reset_counts();
    void queue_fault(uint8_t code, const std::string& text) { faults_.push_back(Fault{code, text}); }

    int fd = -1;            // the pty master: where the host's bytes come from and go to
    bool silent = false;    // the transmit line is cut: bytes vanish
    bool external = false;  // encoder counts come from set_counts, not from the motors
    int32_t external_counts[2] = {0, 0};
    kobot::Sensors sensors;
    int16_t duty[2] = {0, 0};
    double speed_mm_s[2] = {0, 0};
    double free_speed_mm_s[2] = {185.0, 175.0};  // at full duty
    double tau_s = 0.04;
    double mm_per_tick;

  private:
    struct Fault {
        uint8_t code;
        std::string text;
    };
    double position_mm_[2] = {0, 0};
    std::vector<Fault> faults_;
};

#endif
