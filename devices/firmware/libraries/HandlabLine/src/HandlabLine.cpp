// HandlabLine: see HandlabLine.h and devices/serial/PROTOCOLS.md.

#include "HandlabLine.h"

#include <stdlib.h>
#include <string.h>

static const char HEX_DIGITS[] = "0123456789ABCDEF";

HandlabLine::HandlabLine(Stream& port, const HandlabDevice& device)
    : port_(port), dev_(device), inLen_(0), overflow_(false), outLen_(0), cs_(0),
      streaming_(false), counter_(0), nextSampleUs_(0), lastHostMs_(0),
      watchdogTripped_(false), badLines_(0) {}

void HandlabLine::begin() {
  lastHostMs_ = millis();
  beginLine("HELLO");
  add(dev_.kind);
  add(dev_.firmware);
  add((int)HANDLAB_PROTOCOL_VERSION);
  endLine();
}

void HandlabLine::poll() {
  while (port_.available() > 0) {
    int c = port_.read();
    if (c < 0) break;
    if (c == '\n') {
      if (!overflow_ && inLen_ > 0) {
        in_[inLen_] = '\0';
        handleLine();
      }
      inLen_ = 0;
      overflow_ = false;
    } else if (!overflow_) {
      if (inLen_ >= HANDLAB_MAX_LINE) {
        overflow_ = true;  // discard up to the next line end
      } else {
        in_[inLen_++] = (char)c;
      }
    }
  }
  if (dev_.watchdogMs > 0 && !watchdogTripped_ &&
      (unsigned long)(millis() - lastHostMs_) > dev_.watchdogMs) {
    watchdogTripped_ = true;
    if (dev_.safe) dev_.safe();
  }
}

bool HandlabLine::sampleDue() {
  if (!streaming_ || dev_.rateHz <= 0) return false;
  unsigned long period = (unsigned long)(1000000.0 / dev_.rateHz);
  unsigned long now = micros();
  if ((long)(now - nextSampleUs_) < 0) return false;
  nextSampleUs_ += period;
  if ((long)(now - nextSampleUs_) >= 0) nextSampleUs_ = now + period;  // fell behind: resync
  return true;
}

void HandlabLine::handleLine() {
  char* line = in_;
  int n = inLen_;
  while (n > 0 && (line[0] < 0x20 || line[0] > 0x7E)) {  // noise before the line
    ++line;
    --n;
  }
  if (n > 0 && line[n - 1] == '\r') line[--n] = '\0';
  bool good = n >= 4 && line[n - 3] == '*';
  unsigned char cs = 0;
  if (good) {
    for (int i = 0; i < n - 3; ++i) cs ^= (unsigned char)line[i];
    const char* hi = strchr(HEX_DIGITS, line[n - 2]);
    const char* lo = strchr(HEX_DIGITS, line[n - 1]);
    good = hi && lo && line[n - 2] && line[n - 1] &&
           (unsigned char)(((hi - HEX_DIGITS) << 4) | (lo - HEX_DIGITS)) == cs;
  }
  if (!good) {
    ++badLines_;
    error("0", "CHECKSUM");
    return;
  }
  line[n - 3] = '\0';
  lastHostMs_ = millis();
  watchdogTripped_ = false;
  char* fields[HANDLAB_MAX_FIELDS];
  int nf = 0;
  char* p = line;
  while (nf < HANDLAB_MAX_FIELDS) {
    fields[nf++] = p;
    char* sp = strchr(p, ' ');
    if (!sp) break;
    *sp = '\0';
    p = sp + 1;
  }
  dispatch(fields, nf);
}

static bool isSeq(const char* s) {
  if (!*s) return false;
  for (; *s; ++s)
    if (*s < '0' || *s > '9') return false;
  return true;
}

void HandlabLine::dispatch(char** f, int n) {
  if (n < 2 || !isSeq(f[1])) {
    error("0", "ARGS", "missing sequence number");
    return;
  }
  const char* tag = f[0];
  const char* seq = f[1];
  if (!strcmp(tag, "PING")) {
    ok(seq);
  } else if (!strcmp(tag, "ID")) {
    beginReply(seq);
    add(dev_.kind);
    add(dev_.firmware);
    add((int)HANDLAB_PROTOCOL_VERSION);
    add(dev_.nChannels);
    if (dev_.idExtra) dev_.idExtra(*this);
    endLine();
  } else if (!strcmp(tag, "START")) {
    if (dev_.rateHz <= 0) {
      error(seq, "STATE", "no data stream");
      return;
    }
    if (!streaming_) nextSampleUs_ = micros();
    streaming_ = true;
    beginReply(seq);
    add(dev_.rateHz, 1);
    endLine();
  } else if (!strcmp(tag, "STOP")) {
    streaming_ = false;
    ok(seq);
  } else if (!strcmp(tag, "SAFE")) {
    if (dev_.safe) dev_.safe();
    ok(seq);
  } else if (!dev_.command || !dev_.command(*this, tag, seq, f + 2, n - 2)) {
    error(seq, "UNKNOWN", tag);
  }
}

// -- writing --------------------------------------------------------------------------------

void HandlabLine::raw(char c) {
  if (outLen_ < HANDLAB_MAX_LINE - 5) {  // room for "*CS\r\n"
    out_[outLen_++] = c;
    cs_ ^= (unsigned char)c;
  }
}

void HandlabLine::beginLine(const char* tag) {
  outLen_ = 0;
  cs_ = 0;
  for (const char* p = tag; *p; ++p) raw(*p);
}

void HandlabLine::add(const char* text) {
  raw(' ');
  addRaw(text);
}

void HandlabLine::addRaw(const char* text) {
  for (const char* p = text; *p; ++p) raw(*p);
}

void HandlabLine::add(long value) {
  raw(' ');
  addRaw(value);
}

void HandlabLine::add(unsigned long value) {
  raw(' ');
  addRaw(value);
}

void HandlabLine::addRaw(long value) {
  char buf[12];
  ltoa(value, buf, 10);
  addRaw((const char*)buf);
}

void HandlabLine::addRaw(unsigned long value) {
  char buf[12];
  ultoa(value, buf, 10);
  addRaw((const char*)buf);
}

void HandlabLine::add(float value, unsigned char decimals) {
  char buf[24];
  dtostrf(value, 1, decimals, buf);
  add((const char*)buf);
}

void HandlabLine::endLine() {
  out_[outLen_++] = '*';
  out_[outLen_++] = HEX_DIGITS[cs_ >> 4];
  out_[outLen_++] = HEX_DIGITS[cs_ & 0x0F];
  out_[outLen_++] = '\r';
  out_[outLen_++] = '\n';
  port_.write((const uint8_t*)out_, outLen_);
  outLen_ = 0;
  cs_ = 0;
}

void HandlabLine::ok(const char* seq) {
  beginReply(seq);
  endLine();
}

void HandlabLine::beginReply(const char* seq) {
  beginLine("OK");
  add(seq);
}

void HandlabLine::error(const char* seq, const char* code, const char* text) {
  beginLine("ERR");
  add(seq);
  add(code);
  if (text) {
    // the text may hold spaces; each word is a field
    raw(' ');
    addRaw(text);
  }
  endLine();
}

// -- parsing --------------------------------------------------------------------------------

bool HandlabLine::toFloat(const char* s, float* out) {
  if (!s || !*s) return false;
  char* end = 0;
  double v = strtod(s, &end);
  if (!end || *end != '\0') return false;
  if (v != v || v > 1e30 || v < -1e30) return false;  // NaN, infinity
  *out = (float)v;
  return true;
}

bool HandlabLine::toLong(const char* s, long* out) {
  if (!s || !*s) return false;
  char* end = 0;
  long v = strtol(s, &end, 10);
  if (!end || *end != '\0') return false;
  *out = v;
  return true;
}
