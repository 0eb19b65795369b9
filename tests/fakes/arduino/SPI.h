// Host stand-in for the Arduino SPI library: transfers go nowhere (the last 16-bit word sent
// with each chip select is not simulated further).
#ifndef HANDLAB_HOST_SPI_H
#define HANDLAB_HOST_SPI_H
#include <Arduino.h>

#define MSBFIRST 1
#define SPI_MODE0 0

struct SPISettings {
  SPISettings(unsigned long, int, int) {}
};

class SPIClass {
 public:
  void begin() {}
  void beginTransaction(const SPISettings&) {}
  void endTransaction() {}
  uint8_t transfer(uint8_t value) { return value; }
};

extern SPIClass SPI;
#endif
