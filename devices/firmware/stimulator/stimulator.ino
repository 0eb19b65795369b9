// handlab reference firmware: three-channel electrotactile stimulator (paper 001), protocol
// version 1. devices/serial/PROTOCOLS.md section 4.3. Needs the HandlabLine library.
//
// Hardware (per channel A thumb, B index, C other fingers):
//   * an MCP4922 dual 12-bit SPI DAC (chip select CS_PINS[ch]): output A sets the current of a
//     voltage-controlled current source (full scale DAC_FULL_MA), output B the compliance
//     voltage of the electrode driver (full scale DAC_FULL_V);
//   * an H-bridge on the electrode pair: POS_PINS[ch] high drives the positive phase,
//     NEG_PINS[ch] high the negative phase, both low is off (never both high).
// The waveform (paper 001, Table 1): a 1 kHz biphasic square carrier (500 us positive, 500 us
// negative) gated in bursts at the stimulation frequency; the duty is the fraction of each
// burst period the carrier is on. On AVR boards Timer1 updates the outputs every 50 us.
//
// Hard caps, checked before anything is driven: 8.0 mA, 20.0 V, 120 Hz, duty 0.3. A value
// beyond a cap: ERR RANGE and that channel off. Watchdog: every channel off 1 s after the host
// went silent.

#include <Arduino.h>
#include <HandlabLine.h>
#include <SPI.h>

static const int N_CH = 3;
static const float MAX_MA = 8.0, MAX_V = 20.0, MAX_HZ = 120.0, MAX_DUTY = 0.3;
static const float DAC_FULL_MA = 10.0, DAC_FULL_V = 25.0;
static const int CS_PINS[N_CH] = {10, 9, 8};
static const int POS_PINS[N_CH] = {2, 4, 6};
static const int NEG_PINS[N_CH] = {3, 5, 7};
static const unsigned long TICK_US = 50;          // waveform resolution (20 kHz)
static const uint16_t CARRIER_TICKS = 20;          // 1 kHz carrier: 10 ticks +, 10 ticks -

struct Channel {
  uint16_t periodTicks;  // burst period; 0 = off
  uint16_t onTicks;      // carrier time per burst
  uint16_t tick;         // position in the burst period
  uint8_t carrierTick;   // position in the carrier period
  int8_t phase;          // -1, 0, +1 as driven now
};

static volatile Channel channels[N_CH];

static void dacWrite(int ch, uint8_t output, float fraction) {
  if (fraction < 0) fraction = 0;
  if (fraction > 1) fraction = 1;
  uint16_t code = (uint16_t)(fraction * 4095 + 0.5);
  // MCP4922 word: A/B, BUF = 0, GA = 1 (1x), SHDN = 1 (active), 12 data bits
  uint16_t word = (uint16_t)((output ? 0x8000 : 0) | 0x3000 | code);
  SPI.beginTransaction(SPISettings(8000000, MSBFIRST, SPI_MODE0));
  digitalWrite(CS_PINS[ch], LOW);
  SPI.transfer((uint8_t)(word >> 8));
  SPI.transfer((uint8_t)(word & 0xFF));
  digitalWrite(CS_PINS[ch], HIGH);
  SPI.endTransaction();
}

static void drive(int ch, int8_t phase) {
  if (channels[ch].phase == phase) return;
  digitalWrite(POS_PINS[ch], LOW);  // break before make
  digitalWrite(NEG_PINS[ch], LOW);
  if (phase > 0) digitalWrite(POS_PINS[ch], HIGH);
  if (phase < 0) digitalWrite(NEG_PINS[ch], HIGH);
  channels[ch].phase = phase;
}

// Advance every channel's waveform by one tick (the timer interrupt on AVR; loop() elsewhere).
// Counters only, no division: it must finish well within one 50 us tick on a 16 MHz AVR.
static void updateOutputs() {
  for (int ch = 0; ch < N_CH; ++ch) {
    volatile Channel& c = channels[ch];
    int8_t phase = 0;
    if (c.periodTicks > 0) {
      if (c.tick < c.onTicks) phase = c.carrierTick < CARRIER_TICKS / 2 ? 1 : -1;
      if (++c.carrierTick >= CARRIER_TICKS) c.carrierTick = 0;
      if (++c.tick >= c.periodTicks) {
        c.tick = 0;
        c.carrierTick = 0;  // every burst starts with a positive phase
      }
    }
    drive(ch, phase);
  }
}

static void setChannel(int ch, float hz, float duty, float ma, float volts) {
  noInterrupts();
  channels[ch].periodTicks = 0;  // off while the amplitude changes
  drive(ch, 0);
  interrupts();
  if (hz <= 0 || duty <= 0) {
    dacWrite(ch, 0, 0);
    dacWrite(ch, 1, 0);
    return;
  }
  dacWrite(ch, 0, ma / DAC_FULL_MA);
  dacWrite(ch, 1, volts / DAC_FULL_V);
  uint16_t period = (uint16_t)(1000000.0 / TICK_US / hz + 0.5);   // 2 Hz: 10000 ticks
  uint16_t on = (uint16_t)(duty * period + 0.5);
  noInterrupts();
  channels[ch].onTicks = on;
  channels[ch].tick = 0;
  channels[ch].carrierTick = 0;
  channels[ch].periodTicks = period;
  interrupts();
}

static void allOff() {
  for (int ch = 0; ch < N_CH; ++ch) setChannel(ch, 0, 0, 0, 0);
}

static void idExtra(HandlabLine& link) {
  link.add(MAX_MA, 1);
  link.add(MAX_V, 1);
  link.add((long)MAX_HZ);
  link.add(MAX_DUTY, 2);
}

static bool command(HandlabLine& link, const char* tag, const char* seq, char** args, int n) {
  if (!strcmp(tag, "OFF")) {
    allOff();
    link.ok(seq);
    return true;
  }
  if (strcmp(tag, "STIM") != 0) return false;
  long ch;
  float v[4];
  if (n != 5 || !HandlabLine::toLong(args[0], &ch) || ch < 0 || ch >= N_CH) {
    link.error(seq, "ARGS", "expected CH 0..2 FREQ DUTY MA V");
    return true;
  }
  for (int i = 0; i < 4; ++i) {
    if (!HandlabLine::toFloat(args[i + 1], &v[i])) {
      link.error(seq, "ARGS", "not a number");
      return true;
    }
  }
  if (v[0] < 0 || v[0] > MAX_HZ || v[1] < 0 || v[1] > MAX_DUTY || v[2] < 0 || v[2] > MAX_MA ||
      v[3] < 0 || v[3] > MAX_V) {
    setChannel((int)ch, 0, 0, 0, 0);
    link.error(seq, "RANGE", "beyond the stimulation caps");
    return true;
  }
  setChannel((int)ch, v[0], v[1], v[2], v[3]);
  link.ok(seq);
  return true;
}

static const HandlabDevice DEVICE = {"stimulator", "1.0", N_CH, 0.0, 1000,
                                     idExtra, allOff, command};
HandlabLine handlab(Serial, DEVICE);

#if defined(__AVR__)
ISR(TIMER1_COMPA_vect) { updateOutputs(); }

static void startTimer() {  // CTC mode, 16 MHz / 8 / 100 = 20 kHz
  noInterrupts();
  TCCR1A = 0;
  TCCR1B = (1 << WGM12) | (1 << CS11);
  OCR1A = 99;
  TIMSK1 = (1 << OCIE1A);
  interrupts();
}
#endif

void setup() {
  for (int ch = 0; ch < N_CH; ++ch) {
    pinMode(POS_PINS[ch], OUTPUT);
    pinMode(NEG_PINS[ch], OUTPUT);
    digitalWrite(POS_PINS[ch], LOW);
    digitalWrite(NEG_PINS[ch], LOW);
    pinMode(CS_PINS[ch], OUTPUT);
    digitalWrite(CS_PINS[ch], HIGH);
    channels[ch].periodTicks = 0;
    channels[ch].phase = 0;
  }
  SPI.begin();
  allOff();
#if defined(__AVR__)
  startTimer();
#endif
  Serial.begin(115200);
  handlab.begin();
}

#if !defined(__AVR__)
static unsigned long lastTickUs = 0;
#endif

void loop() {
  handlab.poll();
#if !defined(__AVR__)
  unsigned long now = micros();  // no timer interrupt: catch up tick by tick
  while ((unsigned long)(now - lastTickUs) >= TICK_US) {
    lastTickUs += TICK_US;
    updateOutputs();
  }
#endif
}
