// A host (Linux) stand-in for the Arduino core, so that handlab's reference firmware sketches
// build with g++ and run as a process whose Serial is one end of a pty. Test use only: see
// tests/test_serial_firmware.py. Analog inputs read the codes listed in HANDLAB_SIM_ANALOG
// ("a0,a1,..."); output pin changes are logged to HANDLAB_PIN_LOG (see arduino_host.cpp).
#ifndef HANDLAB_HOST_ARDUINO_H
#define HANDLAB_HOST_ARDUINO_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef uint8_t byte;
typedef bool boolean;

#define HIGH 1
#define LOW 0
#define INPUT 0
#define OUTPUT 1
#define INPUT_PULLUP 2
#define A0 14
#define A1 15
#define A2 16
#define A3 17
#define A4 18
#define A5 19
#define A6 20
#define A7 21

unsigned long millis();
unsigned long micros();
void delay(unsigned long ms);
void delayMicroseconds(unsigned int us);
void pinMode(int pin, int mode);
void digitalWrite(int pin, int value);
int digitalRead(int pin);
void analogWrite(int pin, int value);
int analogRead(int pin);
void noInterrupts();
void interrupts();
char* dtostrf(double value, signed char width, unsigned char prec, char* out);
char* ltoa(long value, char* out, int base);
char* ultoa(unsigned long value, char* out, int base);

class Stream {
 public:
  virtual ~Stream() {}
  virtual int available() = 0;
  virtual int read() = 0;
  virtual size_t write(uint8_t c) = 0;
  virtual size_t write(const uint8_t* data, size_t n) = 0;
  size_t print(const char* s) { return write((const uint8_t*)s, strlen(s)); }
  size_t println(const char* s) { return print(s) + print("\r\n"); }
};

class HardwareSerial : public Stream {
 public:
  void begin(unsigned long baud) { (void)baud; }
  int available();
  int read();
  size_t write(uint8_t c) { return write(&c, 1); }
  size_t write(const uint8_t* data, size_t n);
  operator bool() { return true; }
};

extern HardwareSerial Serial;

void setup();
void loop();

#endif
