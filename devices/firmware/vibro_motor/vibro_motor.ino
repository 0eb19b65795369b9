// handlab reference firmware: one vibration motor commanded by on-duration (paper 002),
// protocol version 1. devices/serial/PROTOCOLS.md section 4.4. Needs the HandlabLine library.
//
// Hardware: an eccentric-mass (ERM) motor switched by a logic-level MOSFET (or a motor driver
// such as the DRV2603) on MOTOR_PIN, at the constant intensity MOTOR_PWM; a flyback diode
// across the motor.
//
// Commands: VIB SEQ ON_MS (0..MAX_ON_MS) -> the motor runs for ON_MS from now, then stops;
// a new VIB replaces the running one; VIB SEQ 0 stops it. Watchdog: motor off 1 s after the
// host went silent.

#include <Arduino.h>
#include <HandlabLine.h>

static const int MOTOR_PIN = 9;
static const int MOTOR_PWM = 255;            // constant intensity (paper 002)
static const long MAX_ON_MS = 5000;          // the firmware's cap (not stated in the paper)

static bool running = false;
static unsigned long startedMs = 0;
static unsigned long onMs = 0;

static void motorOff() {
  analogWrite(MOTOR_PIN, 0);
  running = false;
}

static void idExtra(HandlabLine& link) { link.add(MAX_ON_MS); }

static bool command(HandlabLine& link, const char* tag, const char* seq, char** args, int n) {
  if (strcmp(tag, "VIB") != 0) return false;
  long ms;
  if (n != 1 || !HandlabLine::toLong(args[0], &ms) || ms < 0) {
    link.error(seq, "ARGS", "expected ON_MS");
    return true;
  }
  if (ms > MAX_ON_MS) {
    motorOff();
    link.error(seq, "RANGE", "on-time above 5000 ms");
    return true;
  }
  if (ms == 0) {
    motorOff();
  } else {
    startedMs = millis();
    onMs = (unsigned long)ms;
    running = true;
    analogWrite(MOTOR_PIN, MOTOR_PWM);
  }
  link.ok(seq);
  return true;
}

static const HandlabDevice DEVICE = {"vibro-motor", "1.0", 1, 0.0, 1000,
                                     idExtra, motorOff, command};
HandlabLine handlab(Serial, DEVICE);

void setup() {
  pinMode(MOTOR_PIN, OUTPUT);
  motorOff();
  Serial.begin(115200);
  handlab.begin();
}

void loop() {
  handlab.poll();
  if (running && (unsigned long)(millis() - startedMs) >= onMs) motorOff();
}
