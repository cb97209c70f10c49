// Links the core for the ATmega328P with a board that does nothing, so that check-avr.sh can
// show that it compiles for the target and what it costs in flash and RAM.
#include "kobot_core.h"
struct Stub : kobot::Board {
  size_t tx_space() override { return 64; }
  size_t write(const uint8_t*, size_t n) override { return n; }
  void read_sensors(kobot::Sensors& s) override { (void)s; }
  void read_encoders(int32_t& l, int32_t& r) override { l = r = 0; }
  void set_motors(int16_t, int16_t) override {}
};
extern "C" void __cxa_pure_virtual() { while (1) {} }
static Stub board;
int main() {
  static kobot::Firmware fw(board, kobot::default_config());
  volatile uint8_t b = 0;
  for (uint32_t t = 0;; t++) { uint8_t x = b; fw.receive(&x, 1, t); fw.tick(t); }
}
