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
static const uint32_t TWIP_BAUD = 9600;  // HC-05 default; 115200 allows 200 Hz telemetry
static const uint8_t PIN_ENA = 5, PIN_IN1 = 7, PIN_IN2 = 8;   // left motor (PWM on D5)
static const uint8_t PIN_ENB = 6, PIN_IN3 = 9, PIN_IN4 = 10;  // right motor (PWM on D6)
static const uint8_t MPU_ADDR = 0x68;
static const uint16_t TELEMETRY_PERIOD_MS = 40;  // 25 Hz fits 9600 bit/s
static const float TIP_DEG = 45.0f;

static twip_link_t link;
static char frame[TWIP_FRAME_MAX];
static uint8_t drive = 'S';  // the last drive command: obeyed until another arrives
static bool motors_cut = false;

static void send(size_t n) {
  if (n) Serial.write(reinterpret_cast<const uint8_t *>(frame), n);
}

// ---------------------------------------------------------------- sensors
struct Imu {
  float ax, az, gyro_dps;
};

static void mpu_init() {
  Wire.begin();
  Wire.setClock(400000);
  Wire.beginTransmission(MPU_ADDR);
  Wire.write(0x6B);  // PWR_MGMT_1: wake up
  Wire.write(0x00);
  Wire.endTransmission();
  Wire.beginTransmission(MPU_ADDR);
  Wire.write(0x1A);  // CONFIG: DLPF 44 Hz
  Wire.write(0x03);
  Wire.endTransmission();
}

static Imu mpu_read() {
  Wire.beginTransmission(MPU_ADDR);
  Wire.write(0x3B);
  Wire.endTransmission(false);
  Wire.requestFrom(MPU_ADDR, (uint8_t)14);
  int16_t raw[7];
  for (uint8_t i = 0; i < 7; i++) raw[i] = (int16_t)((Wire.read() << 8) | Wire.read());
  Imu m;
  m.ax = raw[0] / 16384.0f;       // g, forward axis
  m.az = raw[2] / 16384.0f;       // g, up axis
  m.gyro_dps = raw[5] / 131.0f;   // deg/s about the wheel axis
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
    float s = p00 + r, k0 = p00 / s, k1 = p10 / s, y = acc_deg - angle;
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
// error (m/s), pitch (rad), pitch rate (rad/s)]; K from sim/lqr.py for the
// paper's robot. Position and velocity need encoders: wire yours in here.
static const float K[4] = {-26.9f, -23.7f, -29.9f, -2.72f};

static void controller(float pitch_deg, float rate_dps, int16_t *pwm_l, int16_t *pwm_r) {
  float x_err = 0, v_err = 0;  // from your encoders and the drive reference
  float u = -(K[0] * x_err + K[1] * v_err + K[2] * pitch_deg * 0.0174533f +
              K[3] * rate_dps * 0.0174533f);
  float turn = drive == 'L' ? -0.15f : (drive == 'R' ? 0.15f : 0.0f);
  float l = constrain(u - turn, -1.0f, 1.0f), r = constrain(u + turn, -1.0f, 1.0f);
  *pwm_l = (int16_t)(255 * l);
  *pwm_r = (int16_t)(255 * r);
}

// ---------------------------------------------------------------- motors
static void motor(uint8_t en, uint8_t in_a, uint8_t in_b, int16_t pwm) {
  digitalWrite(in_a, pwm >= 0 ? HIGH : LOW);
  digitalWrite(in_b, pwm >= 0 ? LOW : HIGH);
  analogWrite(en, (uint8_t)min(abs(pwm), 255));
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
  mpu_init();
  twip_link_init(&link, TWIP_BAUD);
  send(twip_event(&link, frame, millis(), "BOOT", "twip_robot reference firmware"));
}

void loop() {
  static uint32_t last_us = micros(), last_tel_ms = 0;
  uint32_t now_us = micros();
  if (now_us - last_us < 1000) return;  // 1 kHz
  float dt = (now_us - last_us) * 1e-6f;
  last_us = now_us;

  Imu m = mpu_read();
  float acc_deg = atan2(m.ax, m.az) * 57.2958f;
  float pitch = kalman.update(acc_deg, m.gyro_dps, dt);
  float rate = m.gyro_dps - kalman.bias;

  int16_t pwm_l = 0, pwm_r = 0;
  if (!motors_cut && fabs(pitch) > TIP_DEG) {
    motors_cut = true;
    send(twip_event(&link, frame, millis(), "TIP", "pitch past 45 deg, motors cut"));
  }
  if (!motors_cut) controller(pitch, rate, &pwm_l, &pwm_r);
  motor(PIN_ENA, PIN_IN1, PIN_IN2, pwm_l);
  motor(PIN_ENB, PIN_IN3, PIN_IN4, pwm_r);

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
    send(twip_telemetry(&link, frame, now_ms, (int32_t)(pitch * 100), pwm_l, pwm_r));
  }
}
