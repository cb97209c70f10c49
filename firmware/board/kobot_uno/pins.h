// The Kobot board on an Arduino Uno R3 (ATmega328P): every pin and every board constant.
// firmware/README.md has the same as a wiring table; change both together.
#ifndef KOBOT_PINS_H
#define KOBOT_PINS_H

// Serial to the Raspberry Pi: the Uno's USB port (D0/D1 are taken by it).
#define HOST_BAUD 115200

// Wheel encoders (quadrature, open collector: the internal pull-ups are enabled).
// Channel A of each wheel on an external interrupt pin, channel B on a plain input.
#define ENC_LEFT_A 2   // INT0
#define ENC_RIGHT_A 3  // INT1
#define ENC_LEFT_B 4
#define ENC_RIGHT_B 5
// +1 or -1 so that driving forward counts up on both wheels (the motors are mirrored)
#define ENC_LEFT_SIGN 1
#define ENC_RIGHT_SIGN -1

// Motor driver: a TB6612FNG (or any driver with PWM + two direction inputs per motor).
#define MOTOR_STBY 6           // high: driver enabled
#define MOTOR_LEFT_PWM 9       // PWMA, Timer1 OC1A (set to 31 kHz below the audible range)
#define MOTOR_LEFT_IN1 7       // AIN1
#define MOTOR_LEFT_IN2 8       // AIN2
#define MOTOR_RIGHT_PWM 10     // PWMB, Timer1 OC1B
#define MOTOR_RIGHT_IN1 11     // BIN1
#define MOTOR_RIGHT_IN2 12     // BIN2
// +1 or -1 so that a positive duty drives the robot forward
#define MOTOR_LEFT_SIGN 1
#define MOTOR_RIGHT_SIGN -1

// Floor IR sensors (analog outputs, 0..5 V): front, back, left, right.
#define FLOOR_FRONT A0
#define FLOOR_BACK A1
#define FLOOR_LEFT A2
#define FLOOR_RIGHT A3

// The 8-sensor range-and-bearing board on I2C (A4 = SDA, A5 = SCL), 400 kHz.
#define RAB_I2C_ADDRESS 0x42
#define RAB_I2C_HZ 400000L

// Status LED: on while a session runs with the motors commanded.
#define STATUS_LED 13

// Wheel geometry for the speed loop; the same numbers go into hal.kobot.odometry.
// Counts per wheel revolution with the x2 decoding below: 2 x (encoder lines per motor turn) x gear ratio.
#define TICKS_PER_REV 1440.0f
#define WHEEL_RADIUS_MM 19.0f
#define MAX_WHEEL_MM_S 140  // the Kobot's top speed: commands are clamped to it

#endif
