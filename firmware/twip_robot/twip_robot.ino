// twip_robot: reference firmware for the paper's robot on the TWIP/1 link.
//
// ATmega328P (Arduino Nano), MPU6050 on I2C, L298N motor driver, HC-05 on
// the hardware serial port. The link side (frames, checksums, seq, commands,
// telemetry rate) is the twip_link library and is complete. The two blocks
// marked USER CODE -- the pitch estimate and the balance controller -- are
// yours: the versions here are a working starting point (the 2-state Kalman
// filter and the state-feedback law the simulator uses), not a tuned robot.
#include <Arduino.h>
#include <Wire.h>

#include "twip_link.h"

// ---------------------------------------------------------------- wiring
#ifndef BAUD
#define BAUD 9600  // HC-05 default; 115200 allows 200 Hz telemetry (make BAUD=115200)
#endif
static const uint32_t TWIP_BAUD = BAUD;
// at 38400 bit/s and up, telemetry carries the pitch rate and the encoder counts too
static const bool FULL_TELEMETRY = TWIP_BAUD >= 38400;
static const uint8_t PIN_ENA = 5, PIN_IN1 = 7, PIN_IN2 = 8;   // left motor (PWM on D5)
static const uint8_t PIN_ENB = 6, PIN_IN3 = 9, PIN_IN4 = 10;  // right motor (PWM on D6)
// wheel encoders: channel A on an external-interrupt pin, B read for the direction
static const uint8_t PIN_ENC_LA = 2, PIN_ENC_LB = 4;   // left: A on INT0
static const uint8_t PIN_ENC_RA = 3, PIN_ENC_RB = 12;  // right: A on INT1
static const uint8_t MPU_ADDR = 0x68;  // MPU6050 mounted X forward, Y left, Z up
static const uint16_t TELEMETRY_PERIOD_MS = 40;  // 25 Hz fits 9600 bit/s
static const float TIP_DEG = 45.0f;
// Control period, fixed: 1.5 ms (667 Hz). One cycle of this loop takes
// ~20800 of the ATmega's cycles at 16 MHz while balancing (1.3 ms, measured
// under simavr: the float library ~60 %, the I2C read and its interrupts
// ~17 %), so the simulator's 1 kHz does not fit; 1.5 ms leaves ~15 % margin.
// The gains below are the 1 kHz design (docs/hardware.md: what that changes).
static const uint16_t LOOP_US = 1500;
static const float DT = LOOP_US * 1e-6f;

static twip_link_t link;
static char frame[TWIP_FRAME_MAX];
static uint8_t drive = 'S';  // the last drive command: obeyed until another arrives
static bool motors_cut = false;

static void send(size_t n) {
  if (n) Serial.write(reinterpret_cast<const uint8_t *>(frame), n);
}

// ---------------------------------------------------------------- encoders
// Each edge of channel A counts one step, its sign from channel B (A != B
// after the edge: forward). 1400 counts per wheel revolution.
static volatile int32_t enc_left = 0, enc_right = 0;
// (direct pin reads: LA = PD2, LB = PD4, RA = PD3, RB = PB4; digitalRead is ~60 cycles)
static void isr_left() { enc_left += (!(PIND & _BV(2)) != !(PIND & _BV(4))) ? 1 : -1; }
static void isr_right() { enc_right += (!(PIND & _BV(3)) != !(PINB & _BV(4))) ? 1 : -1; }

static void encoders(int32_t *l, int32_t *r) {
  noInterrupts();
  *l = enc_left;
  *r = enc_right;
  interrupts();
}

// ---------------------------------------------------------------- sensors
struct Imu {
  float ax, az, gyro_dps;
};

static void mpu_write(uint8_t reg, uint8_t v) {
  Wire.beginTransmission(MPU_ADDR);
  Wire.write(reg);
  Wire.write(v);
  Wire.endTransmission();
}

static void mpu_init() {
  Wire.begin();
  Wire.setClock(400000);
  mpu_write(0x6B, 0x00);  // PWR_MGMT_1: wake up
  mpu_write(0x1A, 0x03);  // CONFIG: DLPF 44 Hz
}

static Imu mpu_read() {
  Wire.beginTransmission(MPU_ADDR);
  Wire.write(0x3B);
  Wire.endTransmission(false);
  Wire.requestFrom(MPU_ADDR, (uint8_t)12);  // ACCEL_XOUT_H .. GYRO_YOUT_L (no GYRO_Z)
  int16_t raw[6];
  for (uint8_t i = 0; i < 6; i++) {
    uint8_t hi = Wire.read(), lo = Wire.read();  // in this order: high byte first
    raw[i] = (int16_t)((hi << 8) | lo);
  }
  Imu m;
  m.ax = raw[0] / 16384.0f;       // g, forward axis (X)
  m.az = raw[2] / 16384.0f;       // g, up axis (Z)
  m.gyro_dps = raw[5] * (1.0f / 131.0f);  // deg/s about Y (left): + = pitching forward
  return m;
}

// ---------------------------------------------------------------- USER CODE: pitch estimate
// A 2-state (angle, gyro bias) Kalman filter in degrees, as in the common
// Arduino code, with the covariances the simulator found stable
// (Q_angle 1e-4, Q_bias 1e-5, R 0.03; see docs/simulator.md).
struct Kalman {
  float angle = 0, bias = 0, p00 = 1, p01 = 0, p10 = 0, p11 = 1;
  float update(float acc_deg, float gyro_dps, float dt) {
    const float q_angle = 1e-4f, q_bias = 1e-5f, r = 0.03f;
    float rate = gyro_dps - bias;
    angle += dt * rate;
    p00 += dt * (dt * p11 - p01 - p10 + q_angle);
    p01 -= dt * p11;
    p10 -= dt * p11;
    p11 += q_bias * dt;
    float inv_s = 1.0f / (p00 + r), k0 = p00 * inv_s, k1 = p10 * inv_s, y = acc_deg - angle;
    angle += k0 * y;
    bias += k1 * y;
    float a = p00, b = p01;
    p00 -= k0 * a;
    p01 -= k0 * b;
    p10 -= k1 * a;
    p11 -= k1 * b;
    return angle;
  }
};
static Kalman kalman;

// ---------------------------------------------------------------- USER CODE: controller
// State feedback on duty, u = -K x with x = [position error (m), velocity
// error (m/s), pitch (rad), pitch rate (rad/s)]: the discrete LQR sim/lqr.py
// designs for the nominal robot at 1 kHz (Q = diag(1000, 300, 300, 3), R = 1),
// the same law and estimator the simulator's firmware model runs
// (docs/hardware.md). Position and velocity from the wheel encoders and the
// pitch (the wheel turns relative to the body); the drive commands move a
// reference with an acceleration limit; a heading loop on the encoder
// difference keeps the robot straight and turns it on L / R.
static const float K[4] = {-26.8537f, -23.7416f, -29.9244f, -2.72317f};
static const float WHEEL_R = 0.021f, TRACK_W = 0.130f;  // m
static const float RAD_PER_COUNT = 6.2831853f / 1400.0f;
// the loop fits its 1 ms only without float divisions (~500 cycles each): reciprocals
static const float INV_DT = 1.0f / DT, INV_TRACK_W = 1.0f / TRACK_W;
static const float V_DRIVE = 0.10f, A_DRIVE = 0.4f, POS_ERR_MAX = 0.30f;  // m/s, m/s^2, m
static const float TURN_RATE = 60.0f * 0.0174533f;  // rad/s on L / R
static const float K_YAW = 2.0f, K_YAW_RATE = 0.15f;  // duty per rad, per rad/s

static int16_t to_pwm(float duty) {  // -1..1 to -255..255, rounded half away from zero
  float v = constrain(255.0f * duty, -255.0f, 255.0f);
  return (int16_t)(v >= 0 ? v + 0.5f : v - 0.5f);
}

struct Ctl {
  float cnt_prev = 0, v_est = 0, x_ref = 0, v_ref = 0, psi_ref = 0, psi_prev = 0, yaw_rate = 0;
};
static Ctl ctl;

static void controller(float pitch_deg, float rate_dps, int16_t *pwm_l, int16_t *pwm_r) {
  int32_t c_l, c_r;
  encoders(&c_l, &c_r);
  float th = pitch_deg * 0.0174533f, rate = rate_dps * 0.0174533f;
  float avg = 0.5f * (float)(c_l + c_r);
  float d_avg = avg - ctl.cnt_prev;
  ctl.cnt_prev = avg;
  // constants folded: every float multiply is ~130 cycles
  float pos = avg * (WHEEL_R * RAD_PER_COUNT) + WHEEL_R * th;
  float v_raw = d_avg * (WHEEL_R * RAD_PER_COUNT * INV_DT) + WHEEL_R * rate;
  ctl.v_est += (DT / 0.02f) * (v_raw - ctl.v_est);
  float psi = (float)(c_r - c_l) * (WHEEL_R * RAD_PER_COUNT * INV_TRACK_W);
  ctl.yaw_rate += (DT / 0.02f) * ((psi - ctl.psi_prev) * INV_DT - ctl.yaw_rate);
  ctl.psi_prev = psi;
  // references from the last drive command
  float v_tgt = drive == 'F' ? V_DRIVE : (drive == 'B' ? -V_DRIVE : 0.0f);
  float psi_rate = drive == 'L' ? TURN_RATE : (drive == 'R' ? -TURN_RATE : 0.0f);
  ctl.v_ref += constrain(v_tgt - ctl.v_ref, -A_DRIVE * DT, A_DRIVE * DT);
  ctl.x_ref += ctl.v_ref * DT;
  ctl.psi_ref += psi_rate * DT;
  float e_x = constrain(pos - ctl.x_ref, -POS_ERR_MAX, POS_ERR_MAX);
  if (fabs(pos - ctl.x_ref) > POS_ERR_MAX) ctl.x_ref = pos - e_x;  // anti-windup
  float u = -(K[0] * e_x + K[1] * (ctl.v_est - ctl.v_ref) + K[2] * th + K[3] * rate);
  float yaw = K_YAW * (ctl.psi_ref - psi) - K_YAW_RATE * ctl.yaw_rate;
  *pwm_l = to_pwm(u - yaw);
  *pwm_r = to_pwm(u + yaw);
}

// ---------------------------------------------------------------- USER CODE: disturbance
// A DISTURBANCE event (once per boot, as the simulator's model reports the
// obstacle's first contact) when the pitch leaves a 3 deg band around its
// slow average (1 s) while the speed reference has been steady for 1 s: a
// lean the controller did not ask for (a bump, a push), not a commanded start.
// The event waits for room in the UART's transmit buffer: a Serial.write that
// blocks stalls the control loop for tens of ms at 9600 bit/s (firmware in the
// loop shows what that does to the robot on the bump).
static const float DISTURB_DEG = 3.0f, STEADY_S = 1.0f;
static float pitch_avg = 0, steady_s = 0, v_ref_prev = 0;
static bool disturb_seen = false, disturb_told = false;
static uint32_t disturb_ms = 0;

static void watch_disturbance(float pitch) {
  bool steady = ctl.v_ref == v_ref_prev;
  v_ref_prev = ctl.v_ref;
  steady_s = steady ? steady_s + DT : 0.0f;
  if (!disturb_seen && steady_s >= STEADY_S && fabs(pitch - pitch_avg) > DISTURB_DEG) {
    disturb_seen = true;
    disturb_ms = millis();
  }
  if (disturb_seen && !disturb_told && Serial.availableForWrite() >= 40) {
    disturb_told = true;
    send(twip_event(&link, frame, disturb_ms, "DISTURBANCE", "pitch off its band"));
  }
  pitch_avg += (DT / 1.0f) * (pitch - pitch_avg);
}

// ---------------------------------------------------------------- motors
// What digitalWrite / analogWrite do, as direct register writes: the Arduino
// calls cost ~100 cycles each, and the 1 kHz loop has 16000 in all (I2C
// ~3600, estimator and controller most of the rest). Direction: IN1 D7 = PD7,
// IN2 D8 = PB0, IN3 D9 = PB1, IN4 D10 = PB2; PWM: D5 = OC0B, D6 = OC0A
// (timer0 fast PWM, as analogWrite sets it; 0 and 255 are plain pin levels).
static void pwm_out(volatile uint8_t *ocr, uint8_t com, uint8_t pin_bit, uint8_t v) {
  if (v == 0) {
    TCCR0A &= ~com;
    PORTD &= ~pin_bit;
  } else if (v == 255) {
    TCCR0A &= ~com;
    PORTD |= pin_bit;
  } else {
    *ocr = v;
    TCCR0A |= com;
  }
}

static void motors(int16_t l, int16_t r) {
  uint8_t oldsreg = SREG;
  noInterrupts();
  uint8_t pd = PORTD & ~_BV(7), pb = PORTB & ~(_BV(0) | _BV(1) | _BV(2));
  if (l >= 0) pd |= _BV(7); else pb |= _BV(0);
  if (r >= 0) pb |= _BV(1); else pb |= _BV(2);
  PORTD = pd;
  PORTB = pb;
  SREG = oldsreg;
  pwm_out(&OCR0B, _BV(COM0B1), _BV(5), (uint8_t)min(abs(l), 255));
  pwm_out(&OCR0A, _BV(COM0A1), _BV(6), (uint8_t)min(abs(r), 255));
}

// ---------------------------------------------------------------- commands
static void obey(twip_cmd_t c) {
  switch (c) {
    case TWIP_CMD_FORWARD: case TWIP_CMD_BACKWARD: case TWIP_CMD_LEFT:
    case TWIP_CMD_RIGHT: case TWIP_CMD_STOP:
      drive = (uint8_t)c;
      break;
    case TWIP_CMD_LIFT:
      send(twip_event(&link, frame, millis(), "LIFT", "arm raised"));
      break;
    case TWIP_CMD_GRIP:
      send(twip_event(&link, frame, millis(), "GRIP", ""));
      break;
    case TWIP_CMD_OPEN:
      send(twip_event(&link, frame, millis(), "RELEASE", ""));
      break;
    default:
      break;
  }
}

// ---------------------------------------------------------------- setup / loop
void setup() {
  Serial.begin(TWIP_BAUD);
  const uint8_t pins[] = {PIN_ENA, PIN_IN1, PIN_IN2, PIN_ENB, PIN_IN3, PIN_IN4};
  for (uint8_t p : pins) pinMode(p, OUTPUT);
  const uint8_t enc_pins[] = {PIN_ENC_LA, PIN_ENC_LB, PIN_ENC_RA, PIN_ENC_RB};
  for (uint8_t p : enc_pins) pinMode(p, INPUT_PULLUP);
  attachInterrupt(digitalPinToInterrupt(PIN_ENC_LA), isr_left, CHANGE);
  attachInterrupt(digitalPinToInterrupt(PIN_ENC_RA), isr_right, CHANGE);
  mpu_init();
  twip_link_init(&link, TWIP_BAUD);
  send(twip_event(&link, frame, millis(), "BOOT", "twip_robot reference firmware"));
}

void loop() {
  static uint32_t next_us = micros(), last_tel_ms = 0;
  int32_t early_us = (int32_t)(next_us - micros());
  if (early_us > 0) {
    // wait in delayMicroseconds' register-only loop: the same wait on the robot, and
    // under simavr ~10x cheaper to simulate than polling micros() (timer reads)
    if (early_us > 16) delayMicroseconds((unsigned int)(early_us - 12));
    return;
  }
  next_us += LOOP_US;  // fixed period: a late cycle does not shift the next ones

  Imu m = mpu_read();
  float acc_deg = atan2(-m.ax, m.az) * 57.2958f;
  float pitch = kalman.update(acc_deg, m.gyro_dps, DT);
  float rate = m.gyro_dps - kalman.bias;

  int16_t pwm_l = 0, pwm_r = 0;
  if (!motors_cut && fabs(pitch) > TIP_DEG) {
    motors_cut = true;
    send(twip_event(&link, frame, millis(), "TIP", "pitch past 45 deg, motors cut"));
  }
  if (!motors_cut) {
    controller(pitch, rate, &pwm_l, &pwm_r);
    watch_disturbance(pitch);
  }
  motors(pwm_l, pwm_r);

  while (Serial.available()) {
    twip_cmd_t c = twip_command((uint8_t)Serial.read());
    if (c != TWIP_CMD_NONE) {
      obey(c);
      send(twip_ack(&link, frame, millis(), (char)c));
    }
  }

  uint32_t now_ms = millis();
  if (now_ms - last_tel_ms >= TELEMETRY_PERIOD_MS && twip_may_send(&link, now_ms, 36)) {
    last_tel_ms = now_ms;
    if (FULL_TELEMETRY) {
      int32_t c_l, c_r;
      encoders(&c_l, &c_r);
      send(twip_telemetry_ext(&link, frame, now_ms, (int32_t)(pitch * 100), pwm_l, pwm_r,
                              (int32_t)(rate * 10), c_l, c_r));
    } else {
      send(twip_telemetry(&link, frame, now_ms, (int32_t)(pitch * 100), pwm_l, pwm_r));
    }
  }
}
