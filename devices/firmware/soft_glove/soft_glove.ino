// handlab reference firmware: soft-glove control box (paper 000), protocol version 1.
// devices/serial/PROTOCOLS.md section 4.1. Needs the HandlabLine library
// (devices/firmware/libraries/HandlabLine).
//
// Hardware (an Arduino Uno/Mega based box; adapt the pins and calibration below):
//   * three tendon motors (thumb, index, middle), each on an H-bridge channel driven in the
//     closing direction only: PWM pin = commanded force / FORCE_PER_PWM (motor torque, hence
//     tendon force, is proportional to the average motor current);
//   * three FSRs (0-20 N) in voltage dividers with R_DIVIDER to 5 V, on A0..A2.
//
// Commands: F SEQ F_THUMB F_INDEX F_MIDDLE (N, 0..MAX_FORCE_N) -> OK / ERR RANGE (all 0 N).
// Stream: S N FSR_THUMB FSR_INDEX FSR_MIDDLE (N) at 2 Hz, each the mean of the readings
// taken since the previous line. Watchdog: 0 N on every finger 1 s after the host went silent.

#include <Arduino.h>
#include <HandlabLine.h>

static const int N_FINGERS = 3;
static const float MAX_FORCE_N = 30.0;          // the box's hard cap (not stated in the paper)
static const int PWM_PINS[N_FINGERS] = {3, 5, 6};
static const int DIR_PINS[N_FINGERS] = {2, 4, 7};
static const int FSR_PINS[N_FINGERS] = {A0, A1, A2};
// Calibration, per finger: newtons per PWM step of the motor, and the FSR law
// F = FSR_GAIN_N_PER_MS * conductance(mS) (the linear part of an Interlink FSR 402 curve).
static const float FORCE_PER_PWM[N_FINGERS] = {MAX_FORCE_N / 255, MAX_FORCE_N / 255,
                                               MAX_FORCE_N / 255};
static const float R_DIVIDER_OHM = 10000.0;
static const float FSR_GAIN_N_PER_MS[N_FINGERS] = {14.0, 14.0, 14.0};
static const float FSR_RANGE_N = 20.0;

static float commanded[N_FINGERS];
static float fsrSum[N_FINGERS];
static unsigned fsrCount = 0;

static void setForces(const float* f) {
  for (int i = 0; i < N_FINGERS; ++i) {
    commanded[i] = f[i];
    int pwm = (int)(f[i] / FORCE_PER_PWM[i] + 0.5);
    if (pwm < 0) pwm = 0;
    if (pwm > 255) pwm = 255;
    digitalWrite(DIR_PINS[i], HIGH);  // closing direction: the glove never pulls open
    analogWrite(PWM_PINS[i], pwm);
  }
}

static void safeState() {
  const float zero[N_FINGERS] = {0, 0, 0};
  setForces(zero);
}

static float fsrNewton(int pin, int i) {
  int code = analogRead(pin);  // 0..1023 of 5 V
  if (code <= 0) return 0.0;
  if (code >= 1023) return FSR_RANGE_N;
  // divider: V = 5 * R_div / (R_div + R_fsr) -> R_fsr = R_div * (1023 - code) / code
  float rFsr = R_DIVIDER_OHM * (1023.0 - code) / code;
  float millisiemens = 1000.0 / rFsr;
  float f = FSR_GAIN_N_PER_MS[i] * millisiemens;
  return f > FSR_RANGE_N ? FSR_RANGE_N : f;
}

static void idExtra(HandlabLine& link) { link.add(MAX_FORCE_N, 1); }

static bool command(HandlabLine& link, const char* tag, const char* seq, char** args, int n) {
  if (strcmp(tag, "F") != 0) return false;
  float f[N_FINGERS];
  if (n != N_FINGERS) {
    link.error(seq, "ARGS", "expected 3 forces");
    return true;
  }
  for (int i = 0; i < N_FINGERS; ++i) {
    if (!HandlabLine::toFloat(args[i], &f[i])) {
      link.error(seq, "ARGS", "not a number");
      return true;
    }
  }
  for (int i = 0; i < N_FINGERS; ++i) {
    if (f[i] < 0 || f[i] > MAX_FORCE_N) {
      safeState();
      link.error(seq, "RANGE", "force outside 0..30.0 N");
      return true;
    }
  }
  setForces(f);
  link.ok(seq);
  return true;
}

static const HandlabDevice DEVICE = {"soft-glove", "1.0", N_FINGERS, 2.0, 1000,
                                     idExtra, safeState, command};
HandlabLine handlab(Serial, DEVICE);

void setup() {
  for (int i = 0; i < N_FINGERS; ++i) {
    pinMode(PWM_PINS[i], OUTPUT);
    pinMode(DIR_PINS[i], OUTPUT);
  }
  safeState();
  Serial.begin(115200);
  handlab.begin();
}

void loop() {
  handlab.poll();
  for (int i = 0; i < N_FINGERS; ++i) fsrSum[i] += fsrNewton(FSR_PINS[i], i);
  ++fsrCount;
  if (handlab.sampleDue()) {
    handlab.beginLine("S");
    handlab.add(handlab.nextCounter());
    for (int i = 0; i < N_FINGERS; ++i) {
      handlab.add(fsrCount ? fsrSum[i] / fsrCount : 0.0f, 2);
      fsrSum[i] = 0;
    }
    fsrCount = 0;
    handlab.endLine();
  }
}
