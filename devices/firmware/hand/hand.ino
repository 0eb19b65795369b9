// handlab reference firmware: hand controller with the HIT/DLR Prosthetic Hand II layout
// (paper 001: three motors, thumb / index / the other three fingers, a position sensor per
// motor, a torque sensor at each motor's base joint), protocol version 1.
// devices/serial/PROTOCOLS.md section 4.5. Needs the HandlabLine library.
//
// Hardware (adapt pins and calibration): per motor an H-bridge (DIR_PINS, PWM_PINS), a
// potentiometer on the joint (POS_PINS; angle = (code - POS_ZERO) * RAD_PER_CODE) and a strain
// gauge amplifier at the base joint (TORQUE_PINS; torque = (code - TORQUE_ZERO) * NM_PER_CODE).
//
// Control at 500 Hz: every mode moves a position set-point q_ref inside [0, Q_MAX] and a
// proportional position loop drives the motor towards it.
//   V SEQ QD1 QD2 QD3    joint velocities (|QD| <= V_MAX rad/s), integrated into q_ref
//   HOLD / OPEN / PRESHAPE TYPE / FRAME HEX    move q_ref to a posture at MOVE_SPEED
//   CLOSE SEQ T1 T2 T3   close each motor until its torque reaches T (0..T_MAX N m), hold it
// Stream: H N Q1 Q2 Q3 TAU1 TAU2 TAU3 at 50 Hz. Watchdog: HOLD 1 s after the host went silent.

#include <Arduino.h>
#include <HandlabLine.h>

static const int NJ = 3;
static const float Q_MAX = 1.6;         // rad, fully closed (not stated in the paper)
static const float V_MAX = 3.0;         // rad/s, the firmware's velocity cap
static const float T_MAX = 1.5;         // N m, the firmware's closing-torque cap
static const float MOVE_SPEED = 1.0;    // rad/s for OPEN, PRESHAPE, frames and CLOSE
static const float KP_PWM_PER_RAD = 600.0;
static const int DIR_PINS[NJ] = {2, 4, 7};
static const int PWM_PINS[NJ] = {3, 5, 6};
static const int POS_PINS[NJ] = {A0, A1, A2};
static const int TORQUE_PINS[NJ] = {A3, A4, A5};
static const int POS_ZERO[NJ] = {102, 102, 102};
static const float RAD_PER_CODE[NJ] = {0.002, 0.002, 0.002};
static const int TORQUE_ZERO[NJ] = {0, 0, 0};
static const float NM_PER_CODE[NJ] = {0.002, 0.002, 0.002};
static const unsigned long CONTROL_US = 2000;

enum Mode { VELOCITY, POSTURE, TORQUE };
static Mode mode = VELOCITY;
static float qRef[NJ], qd[NJ], target[NJ], torqueTarget[NJ];
static float q[NJ], tau[NJ];
static unsigned long lastControlUs = 0;

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

static void readSensors() {
  for (int j = 0; j < NJ; ++j) {
    q[j] = (analogRead(POS_PINS[j]) - POS_ZERO[j]) * RAD_PER_CODE[j];
    tau[j] = (analogRead(TORQUE_PINS[j]) - TORQUE_ZERO[j]) * NM_PER_CODE[j];
  }
}

static void hold() {
  mode = VELOCITY;
  for (int j = 0; j < NJ; ++j) {
    qd[j] = 0;
    qRef[j] = clampf(q[j], 0, Q_MAX);
  }
}

static void moveTo(float a, float b, float c) {
  mode = POSTURE;
  target[0] = a;
  target[1] = b;
  target[2] = c;
}

static void control(float dt) {
  for (int j = 0; j < NJ; ++j) {
    float step = 0;
    if (mode == VELOCITY) {
      step = qd[j] * dt;
    } else if (mode == POSTURE) {
      step = clampf(target[j] - qRef[j], -MOVE_SPEED * dt, MOVE_SPEED * dt);
    } else if (torqueTarget[j] > 0) {  // TORQUE: close until the torque is reached
      if (tau[j] < torqueTarget[j]) step = MOVE_SPEED * dt;
      else if (tau[j] > 1.05 * torqueTarget[j]) step = -MOVE_SPEED * dt;
    }
    qRef[j] = clampf(qRef[j] + step, 0, Q_MAX);
    float u = KP_PWM_PER_RAD * (qRef[j] - q[j]);
    digitalWrite(DIR_PINS[j], u >= 0 ? HIGH : LOW);
    int pwm = (int)(u >= 0 ? u : -u);
    analogWrite(PWM_PINS[j], pwm > 255 ? 255 : pwm);
  }
}

static void idExtra(HandlabLine& link) {
  link.add(NJ);
  link.add("Nm");
  link.add(V_MAX, 2);
  link.add(T_MAX, 2);
}

static bool numbers(HandlabLine& link, const char* seq, char** args, int n, float* out) {
  if (n != NJ) {
    link.error(seq, "ARGS", "expected 3 values");
    return false;
  }
  for (int j = 0; j < NJ; ++j) {
    if (!HandlabLine::toFloat(args[j], &out[j])) {
      link.error(seq, "ARGS", "not a number");
      return false;
    }
  }
  return true;
}

static int hexNibble(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  return -1;
}

// An instruction frame of the HIT/DLR hand (paper 001, Table 5): F7 00 CMD ARG CMD ARG.
static bool runFrame(HandlabLine& link, const char* seq, const char* hex) {
  uint8_t b[6];
  if (strlen(hex) != 12) {
    link.error(seq, "ARGS", "bad frame");
    return true;
  }
  for (int i = 0; i < 6; ++i) {
    int hi = hexNibble(hex[2 * i]), lo = hexNibble(hex[2 * i + 1]);
    if (hi < 0 || lo < 0) {
      link.error(seq, "ARGS", "bad frame");
      return true;
    }
    b[i] = (uint8_t)((hi << 4) | lo);
  }
  if (b[0] != 0xF7 || b[1] != 0x00 || b[2] != b[4] || b[3] != b[5]) {
    link.error(seq, "ARGS", "bad frame");
    return true;
  }
  if (b[2] == 0xAA && b[3] == 0x11) moveTo(Q_MAX, Q_MAX, Q_MAX);    // grasp
  else if (b[2] == 0xAD && b[3] == 0x41) moveTo(0, 0, 0);           // unclench
  else if (b[2] == 0xAC && b[3] == 0x31) moveTo(Q_MAX, Q_MAX, 0);   // pinch
  else {
    link.error(seq, "ARGS", "unknown frame");
    return true;
  }
  link.ok(seq);
  return true;
}

static bool command(HandlabLine& link, const char* tag, const char* seq, char** args, int n) {
  float v[NJ];
  if (!strcmp(tag, "V")) {
    if (!numbers(link, seq, args, n, v)) return true;
    for (int j = 0; j < NJ; ++j) {
      if (v[j] > V_MAX || v[j] < -V_MAX) {
        hold();
        link.error(seq, "RANGE", "velocity above 3.00 rad/s");
        return true;
      }
    }
    if (mode != VELOCITY) hold();
    for (int j = 0; j < NJ; ++j) qd[j] = v[j];
  } else if (!strcmp(tag, "HOLD")) {
    hold();
  } else if (!strcmp(tag, "OPEN")) {
    moveTo(0, 0, 0);
  } else if (!strcmp(tag, "PRESHAPE")) {
    if (n != 1) {
      link.error(seq, "ARGS", "expected grasp, hook or pinch");
      return true;
    }
    if (!strcmp(args[0], "grasp")) moveTo(0.5, 0.4, 0.4);
    else if (!strcmp(args[0], "hook")) moveTo(0.0, 0.8, 0.8);
    else if (!strcmp(args[0], "pinch")) moveTo(0.6, 0.6, Q_MAX);
    else {
      link.error(seq, "ARGS", "expected grasp, hook or pinch");
      return true;
    }
  } else if (!strcmp(tag, "CLOSE")) {
    if (!numbers(link, seq, args, n, v)) return true;
    for (int j = 0; j < NJ; ++j) {
      if (v[j] < 0 || v[j] > T_MAX) {
        hold();
        link.error(seq, "RANGE", "closing torque outside 0..1.50 Nm");
        return true;
      }
    }
    if (mode == VELOCITY) {
      for (int j = 0; j < NJ; ++j) qd[j] = 0;
    }
    mode = TORQUE;
    for (int j = 0; j < NJ; ++j) torqueTarget[j] = v[j];
  } else if (!strcmp(tag, "FRAME")) {
    if (n != 1) {
      link.error(seq, "ARGS", "bad frame");
      return true;
    }
    return runFrame(link, seq, args[0]);
  } else {
    return false;
  }
  link.ok(seq);
  return true;
}

static const HandlabDevice DEVICE = {"hand", "1.0", NJ, 50.0, 1000, idExtra, hold, command};
HandlabLine handlab(Serial, DEVICE);

void setup() {
  for (int j = 0; j < NJ; ++j) {
    pinMode(DIR_PINS[j], OUTPUT);
    pinMode(PWM_PINS[j], OUTPUT);
    analogWrite(PWM_PINS[j], 0);
  }
  readSensors();
  hold();
  Serial.begin(115200);
  handlab.begin();
  lastControlUs = micros();
}

void loop() {
  handlab.poll();
  unsigned long now = micros();
  if ((unsigned long)(now - lastControlUs) >= CONTROL_US) {
    float dt = (now - lastControlUs) * 1e-6;
    lastControlUs = now;
    readSensors();
    control(dt);
  }
  if (handlab.sampleDue()) {
    handlab.beginLine("H");
    handlab.add(handlab.nextCounter());
    for (int j = 0; j < NJ; ++j) handlab.add(q[j], 3);
    for (int j = 0; j < NJ; ++j) handlab.add(tau[j], 3);
    handlab.endLine();
  }
}
