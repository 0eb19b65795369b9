// HandlabLine: the device side of the handlab serial line protocol, version 1
// (devices/serial/PROTOCOLS.md in the handlab source tree).
//
// One ASCII line per message, "PAYLOAD*CS\r\n", CS = XOR of the payload bytes as two
// upper-case hex digits. The library assembles and checks incoming lines, answers the common
// commands (PING, ID, START, STOP, SAFE), hands every other command to the sketch, and runs
// the host watchdog: when no valid line has come from the host for `watchdogMs`, it calls the
// sketch's safe() once.
//
// Install: copy this folder to <sketchbook>/libraries/HandlabLine (or use the Arduino IDE's
// "Add .ZIP Library"), then #include <HandlabLine.h> in a sketch.

#ifndef HANDLAB_LINE_H
#define HANDLAB_LINE_H

#include <Arduino.h>

#define HANDLAB_PROTOCOL_VERSION 1
#define HANDLAB_MAX_LINE 192
#define HANDLAB_MAX_FIELDS 20

class HandlabLine;

// What a sketch tells the library about its device.
struct HandlabDevice {
  const char* kind;        // "soft-glove", "smart-glove", "stimulator", "vibro-motor", "hand"
  const char* firmware;    // firmware version, e.g. "1.0"
  int nChannels;           // NCH of the ID reply
  float rateHz;            // data stream rate; 0 for a device without a stream
  unsigned long watchdogMs;  // 0: no host watchdog (an input-only device)
  // Append the kind-specific fields of the ID reply (may be NULL).
  void (*idExtra)(HandlabLine& link);
  // Put every output in its safe state (may be NULL for input-only devices).
  void (*safe)();
  // Run a device command: reply with link.ok(seq)/link.reply... or link.error(seq, ...).
  // Return false if the tag is not a command of this device (the library answers UNKNOWN).
  bool (*command)(HandlabLine& link, const char* tag, const char* seq, char** args, int nArgs);
};

class HandlabLine {
 public:
  HandlabLine(Stream& port, const HandlabDevice& device);

  // Send HELLO (call at the end of setup()).
  void begin();
  // Read what has arrived, run complete lines, and check the host watchdog. Call often.
  void poll();

  // True between START and STOP (or after startStreaming()).
  bool streaming() const { return streaming_; }
  void startStreaming() { streaming_ = true; }
  // True when a sample is due at the device's rate (and advances the schedule).
  bool sampleDue();
  // The counter for the next data line (0..65535, wrapping).
  unsigned nextCounter() { unsigned n = counter_; counter_ = (counter_ + 1) & 0xFFFF; return n; }

  // -- writing lines: begin, add fields, end (the checksum is computed as fields are added)
  void beginLine(const char* tag);
  void add(const char* text);
  void add(long value);
  void add(unsigned long value);
  void add(int value) { add((long)value); }
  void add(unsigned value) { add((unsigned long)value); }
  void add(float value, unsigned char decimals);
  // Append without the separating space (for data lines of another layout, e.g. "S,1,2").
  void addRaw(const char* text);
  void addRaw(long value);
  void addRaw(unsigned long value);
  void endLine();

  // "OK SEQ" (begin + end); use beginReply(seq) ... endLine() to add fields.
  void ok(const char* seq);
  void beginReply(const char* seq);
  // "ERR SEQ CODE [TEXT]"
  void error(const char* seq, const char* code, const char* text = 0);

  // Parse helpers: true when the whole string is a number.
  static bool toFloat(const char* s, float* out);
  static bool toLong(const char* s, long* out);

  unsigned long badLines() const { return badLines_; }

 private:
  void handleLine();
  void dispatch(char** fields, int n);
  void raw(char c);

  Stream& port_;
  const HandlabDevice& dev_;
  char in_[HANDLAB_MAX_LINE + 1];
  int inLen_;
  bool overflow_;
  char out_[HANDLAB_MAX_LINE + 1];
  int outLen_;
  unsigned char cs_;
  bool streaming_;
  unsigned counter_;
  unsigned long nextSampleUs_;
  unsigned long lastHostMs_;
  bool watchdogTripped_;
  unsigned long badLines_;
};

#endif
