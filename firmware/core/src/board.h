// What the core needs from the hardware.  A board layer implements it for one board; the host
// build implements it for a simulated robot.  Every call returns at once: the core never waits.
#ifndef KOBOT_BOARD_H
#define KOBOT_BOARD_H

#include <stddef.h>
#include <stdint.h>

#include "protocol.h"

namespace kobot {

struct Sensors {
    uint16_t floor[4];     // raw ADC counts: front, back, left, right
    Rab rab[kRabSensors];  // the range-and-bearing ring, sensor k at 45 k deg counter-clockwise
};

class Board {
  public:
    // How many bytes the transmit path takes right now without waiting (free UART buffer).
    virtual size_t tx_space() = 0;
    // Queues bytes for the host and returns how many it took; never waits.
    virtual size_t write(const uint8_t* data, size_t len) = 0;
    // Samples the floor IR and range-and-bearing sensors (once per SENSOR report).
    virtual void read_sensors(Sensors& out) = 0;
    // The cumulative encoder counts, forward positive (consistent with the interrupt handlers).
    virtual void read_encoders(int32_t& left, int32_t& right) = 0;
    // Drives the motors: duty in 1/1000 of full, positive forward, 0 stops.
    virtual void set_motors(int16_t left, int16_t right) = 0;
    // A fault the board noticed since the last call (a sensor that stopped answering, a motor
    // driver's fault line): sets an error code (err::) and a short ASCII text, returns true.
    virtual bool poll_fault(uint8_t& code, char* text, size_t cap) {
        (void)code;
        (void)text;
        (void)cap;
        return false;
    }

  protected:
    ~Board() {}
};

}  // namespace kobot

#endif
