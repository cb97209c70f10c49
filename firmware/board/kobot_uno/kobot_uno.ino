// Kobot firmware, board layer for an Arduino Uno R3 (ATmega328P, 16 MHz): firmware/README.md.
// Everything the protocol needs is in the portable core (firmware/core, the KobotCore library);
// this file only reads the hardware and drives it.  Pins and board constants: pins.h.
#include <Arduino.h>
#include <Wire.h>
#include <kobot_core.h>

#include "pins.h"

namespace {

// left, right; written by the interrupts below.  Unsigned, so that it wraps (defined) after 2^32
// counts like the host expects, where a signed counter would overflow (undefined) after 2^31.
volatile uint32_t encoder_count[2];

// x2 decoding: an interrupt on both edges of channel A; channel B tells the direction.
void on_left_a() {
    bool forward = digitalRead(ENC_LEFT_A) == digitalRead(ENC_LEFT_B);
    encoder_count[0] += static_cast<uint32_t>(forward ? ENC_LEFT_SIGN : -ENC_LEFT_SIGN);
}

void on_right_a() {
    bool forward = digitalRead(ENC_RIGHT_A) == digitalRead(ENC_RIGHT_B);
    encoder_count[1] += static_cast<uint32_t>(forward ? ENC_RIGHT_SIGN : -ENC_RIGHT_SIGN);
}

void drive_motor(uint8_t pwm, uint8_t in1, uint8_t in2, int16_t duty) {
    if (duty == 0) {  // short brake: both inputs high, full PWM
        digitalWrite(in1, HIGH);
        digitalWrite(in2, HIGH);
        analogWrite(pwm, 255);
        return;
    }
    digitalWrite(in1, duty > 0 ? HIGH : LOW);
    digitalWrite(in2, duty > 0 ? LOW : HIGH);
    int32_t magnitude = duty > 0 ? duty : -duty;
    analogWrite(pwm, static_cast<int>(magnitude * 255 / kobot::kDutyMax));
}

class UnoBoard : public kobot::Board {
  public:
    size_t tx_space() override { return static_cast<size_t>(Serial.availableForWrite()); }

    size_t write(const uint8_t* data, size_t len) override { return Serial.write(data, len); }

    void read_sensors(kobot::Sensors& out) override {
        out.floor[0] = analogRead(FLOOR_FRONT);
        out.floor[1] = analogRead(FLOOR_BACK);
        out.floor[2] = analogRead(FLOOR_LEFT);
        out.floor[3] = analogRead(FLOOR_RIGHT);
        read_rab(out.rab);
    }

    void read_encoders(int32_t& left, int32_t& right) override {
        noInterrupts();  // a 32-bit read takes four instructions on an 8-bit MCU
        uint32_t l = encoder_count[0], r = encoder_count[1];
        interrupts();
        left = static_cast<int32_t>(l);  // two's complement: the wire carries the same 32 bits
        right = static_cast<int32_t>(r);
    }

    void set_motors(int16_t left, int16_t right) override {
        drive_motor(MOTOR_LEFT_PWM, MOTOR_LEFT_IN1, MOTOR_LEFT_IN2, MOTOR_LEFT_SIGN * left);
        drive_motor(MOTOR_RIGHT_PWM, MOTOR_RIGHT_IN1, MOTOR_RIGHT_IN2, MOTOR_RIGHT_SIGN * right);
    }

    bool poll_fault(uint8_t& code, char* text, size_t cap) override {
        if (rab_ok_ == rab_reported_) return false;
        rab_reported_ = rab_ok_;
        code = rab_ok_ ? kobot::err::kInternal : kobot::err::kSensorFault;
        strncpy(text, rab_ok_ ? "rab board answers again" : "rab board not answering", cap - 1);
        text[cap - 1] = 0;
        return true;
    }

  private:
    // The RAB board's register 0: 8 x (kind u8, range_mm u16 little-endian), sensor 0 first.
    void read_rab(kobot::Rab rab[kobot::kRabSensors]) {
        const uint8_t n = 3 * kobot::kRabSensors;
        uint8_t raw[n];
        const uint8_t address = RAB_I2C_ADDRESS;  // uint8_t: Wire's requestFrom overloads are otherwise ambiguous
        Wire.beginTransmission(address);
        Wire.write(static_cast<uint8_t>(0));
        bool ok = Wire.endTransmission(false) == 0 && Wire.requestFrom(address, n) == n;
        for (uint8_t i = 0; ok && i < n; i++) raw[i] = static_cast<uint8_t>(Wire.read());
        rab_ok_ = ok;
        for (int k = 0; k < kobot::kRabSensors; k++) {
            rab[k].kind = ok ? raw[3 * k] : kobot::kRabNone;  // nothing known: nothing reported
            rab[k].range_mm = ok ? kobot::get_u16(raw + 3 * k + 1) : 0;
        }
    }

    bool rab_ok_ = true;
    bool rab_reported_ = true;
};

UnoBoard board;
kobot::Firmware* firmware = nullptr;

kobot::FirmwareConfig make_config() {
    kobot::FirmwareConfig c = kobot::default_config();
    c.wheels.mm_per_tick = 2.0f * 3.14159265f * WHEEL_RADIUS_MM / TICKS_PER_REV;
    c.wheels.max_mm_s = MAX_WHEEL_MM_S;
    return c;
}

}  // namespace

void setup() {
    pinMode(MOTOR_STBY, OUTPUT);
    const uint8_t outputs[] = {MOTOR_LEFT_PWM,  MOTOR_LEFT_IN1,  MOTOR_LEFT_IN2, MOTOR_RIGHT_PWM,
                               MOTOR_RIGHT_IN1, MOTOR_RIGHT_IN2, STATUS_LED};
    for (uint8_t pin : outputs) pinMode(pin, OUTPUT);
    TCCR1B = (TCCR1B & 0xF8) | 0x01;  // Timer1 without prescaler: 31 kHz PWM on pins 9 and 10
    const uint8_t encoders[] = {ENC_LEFT_A, ENC_LEFT_B, ENC_RIGHT_A, ENC_RIGHT_B};
    for (uint8_t pin : encoders) pinMode(pin, INPUT_PULLUP);
    attachInterrupt(digitalPinToInterrupt(ENC_LEFT_A), on_left_a, CHANGE);
    attachInterrupt(digitalPinToInterrupt(ENC_RIGHT_A), on_right_a, CHANGE);
    Wire.begin();
    Wire.setClock(RAB_I2C_HZ);
    Wire.setWireTimeout(3000, true);  // a hung bus costs 3 ms, never the deadman
    Serial.begin(HOST_BAUD);
    static kobot::Firmware core(board, make_config());  // stops the motors first thing
    firmware = &core;
    digitalWrite(MOTOR_STBY, HIGH);
}

void loop() {
    uint32_t now = millis();
    uint8_t buf[32];
    size_t n = 0;
    while (n < sizeof buf && Serial.available() > 0) buf[n++] = static_cast<uint8_t>(Serial.read());
    if (n) firmware->receive(buf, n, now);
    firmware->tick(now);
    digitalWrite(STATUS_LED, firmware->armed() ? HIGH : LOW);
}
