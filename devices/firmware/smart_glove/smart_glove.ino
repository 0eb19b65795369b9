// handlab reference firmware: smart glove on an Arduino Mega 2560 (paper 003), protocol
// version 1. devices/serial/PROTOCOLS.md section 4.2; the sample line is the format of
// devices/smart_glove.py: "S,<seq>,<t_ms>,<index>,<middle>,<fsr>*<hh>\r\n". Needs the
// HandlabLine library.
//
// Hardware: SparkFun Qwiic Flex Glove Controller (ADS1015 12-bit ADC over I2C, address 0x48;
// index flex sensor on AIN0, middle on AIN1), read single-ended at PGA +-2.048 V; an Interlink
// FSR on the thumb in a 10 kOhm divider to 5 V on A0.
//
// The board prints a comment banner and HELLO after reset and streams from boot at 50 Hz
// (not stated in the paper), as the paper's sketch prints one line per sample; it also
// answers PING, ID, START and STOP so that the handlab driver can check it.

#include <Arduino.h>
#include <HandlabLine.h>
#include <Wire.h>

static const uint8_t ADS1015_ADDRESS = 0x48;
static const int FSR_PIN = A0;
static const float RATE_HZ = 50.0;

// ADS1015 config register: OS = 1 (start), MUX = 1xx (AINx vs GND), PGA = 010 (+-2.048 V),
// MODE = 1 (single shot), DR = 100 (1600 SPS), comparator disabled (COMP_QUE = 11).
static uint16_t adsConfig(uint8_t channel) {
  return (uint16_t)(0x8000 | ((uint16_t)(4 + channel) << 12) | (2 << 9) | (1 << 8) | (4 << 5) |
                    0x0003);
}

static bool adsWrite(uint8_t reg, uint16_t value) {
  Wire.beginTransmission(ADS1015_ADDRESS);
  Wire.write(reg);
  Wire.write((uint8_t)(value >> 8));
  Wire.write((uint8_t)(value & 0xFF));
  return Wire.endTransmission() == 0;
}

static bool adsRead(uint8_t reg, uint16_t* value) {
  Wire.beginTransmission(ADS1015_ADDRESS);
  Wire.write(reg);
  if (Wire.endTransmission() != 0) return false;
  if (Wire.requestFrom(ADS1015_ADDRESS, (uint8_t)2) != 2) return false;
  uint16_t hi = (uint16_t)Wire.read();
  uint16_t lo = (uint16_t)Wire.read();
  *value = (uint16_t)((hi << 8) | lo);
  return true;
}

// One single-ended conversion: the 12-bit code, 0..2047 (or -1 when the ADC does not answer).
static int readFlex(uint8_t channel) {
  if (!adsWrite(0x01, adsConfig(channel))) return -1;
  unsigned long t0 = micros();
  uint16_t cfg = 0;
  do {  // OS reads 1 when the conversion is done (0.63 ms at 1600 SPS)
    if (!adsRead(0x01, &cfg)) return -1;
  } while (!(cfg & 0x8000) && (unsigned long)(micros() - t0) < 3000);
  uint16_t raw;
  if (!adsRead(0x00, &raw)) return -1;
  int code = (int16_t)raw >> 4;  // left-justified 12-bit two's complement
  return code < 0 ? 0 : code;     // single ended: never below ground
}

static const HandlabDevice DEVICE = {"smart-glove", "1.0", 3, RATE_HZ, 0, 0, 0, 0};
HandlabLine handlab(Serial, DEVICE);
static unsigned long seq = 0;
static unsigned long adcErrors = 0;

void setup() {
  Wire.begin();
  Wire.setClock(400000);
  Serial.begin(115200);
  Serial.println("# handlab smart-glove 1 rate_hz=50");
  handlab.begin();
  handlab.startStreaming();
}

void loop() {
  handlab.poll();
  if (!handlab.sampleDue()) return;
  unsigned long tMs = millis();
  int index = readFlex(0);
  int middle = readFlex(1);
  int fsr = analogRead(FSR_PIN);
  if (index < 0 || middle < 0) {  // no ADC: the sample is skipped and the gap shows in seq
    ++adcErrors;
    ++seq;
    return;
  }
  handlab.beginLine("S");
  handlab.addRaw(",");
  handlab.addRaw(seq++);
  handlab.addRaw(",");
  handlab.addRaw(tMs);
  handlab.addRaw(",");
  handlab.addRaw((long)index);
  handlab.addRaw(",");
  handlab.addRaw((long)middle);
  handlab.addRaw(",");
  handlab.addRaw((long)fsr);
  handlab.endLine();
}
