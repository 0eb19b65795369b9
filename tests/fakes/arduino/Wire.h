// Host stand-in for the Arduino Wire (I2C) library with one simulated ADS1015 at 0x48:
// conversions of AIN0..AIN3 return the 12-bit codes listed in HANDLAB_SIM_ADS ("c0,c1,...").
#ifndef HANDLAB_HOST_WIRE_H
#define HANDLAB_HOST_WIRE_H
#include <Arduino.h>

class TwoWire {
 public:
  void begin() {}
  void setClock(unsigned long) {}
  void beginTransmission(uint8_t address);
  size_t write(uint8_t value);
  uint8_t endTransmission(bool stop = true);
  uint8_t requestFrom(uint8_t address, uint8_t n);
  int available();
  int read();

 private:
  uint8_t address_ = 0, tx_[4] = {0}, txLen_ = 0, rx_[4] = {0}, rxLen_ = 0, rxPos_ = 0;
  uint8_t pointer_ = 0;
  uint16_t config_ = 0x8583;
};

extern TwoWire Wire;
#endif
