// Host runtime for the Arduino stand-in (see Arduino.h): Serial is the master end of a pty
// whose file descriptor is in HANDLAB_SERIAL_FD. Like an Arduino with DTR auto-reset, the
// "board" waits until the host opens the pty, boots (HANDLAB_BOOT_MS, input discarded), runs
// setup() and loop(), and resets (re-executes itself) whenever the host closes and reopens the
// port.
#include <Arduino.h>
#include <SPI.h>
#include <Wire.h>

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <time.h>
#include <unistd.h>

HardwareSerial Serial;
TwoWire Wire;
SPIClass SPI;

static int g_fd = -1;
static uint8_t g_rx[4096];
static int g_rxLen = 0, g_rxPos = 0;
static struct timespec g_t0;
static int g_analog[8];
static int g_ads[4];

static void parseList(const char* env, int* out, int n) {
  const char* s = getenv(env);
  for (int i = 0; i < n && s && *s; ++i) {
    out[i] = atoi(s);
    s = strchr(s, ',');
    if (s) ++s;
  }
}

unsigned long micros() {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (unsigned long)((t.tv_sec - g_t0.tv_sec) * 1000000L + (t.tv_nsec - g_t0.tv_nsec) / 1000);
}
unsigned long millis() { return micros() / 1000; }
void delay(unsigned long ms) { usleep(ms * 1000); }
void delayMicroseconds(unsigned int us) { usleep(us); }
// Outputs: every change is appended to the file named by HANDLAB_PIN_LOG as
// "<millis> <D|A> <pin> <value>" (D: digitalWrite, A: analogWrite).
static FILE* g_pinLog = 0;
static int g_pins[2][64];
static void logPin(int kind, int pin, int value) {
  if (!g_pinLog || pin < 0 || pin >= 64 || g_pins[kind][pin] == value) return;
  g_pins[kind][pin] = value;
  fprintf(g_pinLog, "%lu %c %d %d\n", millis(), kind ? 'A' : 'D', pin, value);
  fflush(g_pinLog);
}
void pinMode(int, int) {}
void digitalWrite(int pin, int value) { logPin(0, pin, value); }
int digitalRead(int) { return LOW; }
void analogWrite(int pin, int value) { logPin(1, pin, value); }
int analogRead(int pin) { return (pin >= A0 && pin <= A7) ? g_analog[pin - A0] : 0; }
void noInterrupts() {}
void interrupts() {}

char* dtostrf(double value, signed char width, unsigned char prec, char* out) {
  sprintf(out, "%*.*f", width, prec, value);
  return out;
}
char* ltoa(long value, char* out, int) {
  sprintf(out, "%ld", value);
  return out;
}
char* ultoa(unsigned long value, char* out, int) {
  sprintf(out, "%lu", value);
  return out;
}

static bool hostOpen() {
  struct pollfd p = {g_fd, POLLIN, 0};
  poll(&p, 1, 0);
  return !(p.revents & POLLHUP);
}

int HardwareSerial::available() {
  if (g_rxPos >= g_rxLen) {
    g_rxPos = g_rxLen = 0;
    if (!hostOpen()) return 0;
    ssize_t n = ::read(g_fd, g_rx, sizeof g_rx);
    if (n > 0) g_rxLen = (int)n;
  }
  return g_rxLen - g_rxPos;
}
int HardwareSerial::read() { return available() > 0 ? g_rx[g_rxPos++] : -1; }
size_t HardwareSerial::write(const uint8_t* data, size_t n) {
  size_t done = 0;
  while (done < n && hostOpen()) {
    ssize_t w = ::write(g_fd, data + done, n - done);
    if (w > 0) done += (size_t)w;
    else if (errno == EAGAIN) usleep(100);
    else break;
  }
  return done;
}

// ADS1015: register 0x01 = config (a write with OS set starts a conversion), 0x00 = result.
void TwoWire::beginTransmission(uint8_t address) { address_ = address; txLen_ = 0; }
size_t TwoWire::write(uint8_t value) {
  if (txLen_ < sizeof tx_) tx_[txLen_++] = value;
  return 1;
}
uint8_t TwoWire::endTransmission(bool) {
  if (address_ != 0x48) return 2;  // NACK on address
  if (txLen_ >= 1) pointer_ = tx_[0];
  if (txLen_ == 3 && pointer_ == 0x01) config_ = (uint16_t)((tx_[1] << 8) | tx_[2]);
  return 0;
}
uint8_t TwoWire::requestFrom(uint8_t address, uint8_t n) {
  if (address != 0x48 || n != 2) return 0;
  uint16_t value = config_ & 0x7FFF;  // conversions finish at once: OS reads 1
  value |= 0x8000;
  if (pointer_ == 0x00) {
    int ch = ((config_ >> 12) & 0x7) - 4;  // single-ended AIN0..AIN3
    value = (uint16_t)((ch >= 0 && ch < 4 ? g_ads[ch] : 0) << 4);
  }
  rx_[0] = (uint8_t)(value >> 8);
  rx_[1] = (uint8_t)(value & 0xFF);
  rxLen_ = 2;
  rxPos_ = 0;
  return 2;
}
int TwoWire::available() { return rxLen_ - rxPos_; }
int TwoWire::read() { return rxPos_ < rxLen_ ? rx_[rxPos_++] : -1; }

int main(int argc, char** argv) {
  (void)argc;
  const char* fd = getenv("HANDLAB_SERIAL_FD");
  if (!fd) {
    fprintf(stderr, "HANDLAB_SERIAL_FD is not set\n");
    return 2;
  }
  g_fd = atoi(fd);
  fcntl(g_fd, F_SETFL, fcntl(g_fd, F_GETFL) | O_NONBLOCK);
  parseList("HANDLAB_SIM_ANALOG", g_analog, 8);
  parseList("HANDLAB_SIM_ADS", g_ads, 4);
  const char* pinLog = getenv("HANDLAB_PIN_LOG");
  if (pinLog) g_pinLog = fopen(pinLog, "a");
  memset(g_pins, 0xFF, sizeof g_pins);
  const char* boot = getenv("HANDLAB_BOOT_MS");
  while (!hostOpen()) usleep(1000);
  clock_gettime(CLOCK_MONOTONIC, &g_t0);
  unsigned long bootMs = boot ? strtoul(boot, 0, 10) : 0;
  while (millis() < bootMs) {  // the bootloader: input is lost
    uint8_t junk[256];
    if (::read(g_fd, junk, sizeof junk) <= 0) usleep(1000);
  }
  setup();
  for (;;) {
    loop();
    if (!hostOpen()) {  // the host closed the port; opening it again resets the board
      while (!hostOpen()) usleep(1000);
      execv("/proc/self/exe", argv);
      return 3;
    }
    usleep(200);
  }
}
