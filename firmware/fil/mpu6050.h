/* A virtual MPU6050 on simavr's TWI bus: the registers a balancing sketch
 * uses (PWR_MGMT_1, CONFIG, GYRO_CONFIG, ACCEL_CONFIG, the 14-byte burst
 * from ACCEL_XOUT_H, WHO_AM_I), scaled as the chip does (+/-2 g = 16384
 * LSB/g and +/-250 deg/s = 131 LSB/(deg/s) by default, the FS_SEL ranges
 * otherwise), saturating at int16, through the low-pass filter the CONFIG
 * register's DLPF_CFG selects. Asleep (all data zero) until PWR_MGMT_1's
 * SLEEP bit is cleared, as after power-up. */
#ifndef TWIP_MPU6050_H
#define TWIP_MPU6050_H

#include <stdint.h>

#include "sim_avr.h"
#include "sim_irq.h"

enum {
    MPU_SMPLRT_DIV = 0x19,
    MPU_CONFIG = 0x1A,
    MPU_GYRO_CONFIG = 0x1B,
    MPU_ACCEL_CONFIG = 0x1C,
    MPU_ACCEL_XOUT_H = 0x3B,
    MPU_PWR_MGMT_1 = 0x6B,
    MPU_WHO_AM_I = 0x75,
};

typedef struct mpu6050_t {
    avr_irq_t *irq; /* TWI_IRQ_INPUT / TWI_IRQ_OUTPUT of this slave */
    uint8_t addr;   /* 7-bit */
    uint8_t selected, index, reg_ptr;
    uint8_t reg[128];
    double acc_f[3], gyro_f[3]; /* DLPF state, g and deg/s */
    uint32_t bytes_read;
} mpu6050_t;

void mpu6050_init(avr_t *avr, mpu6050_t *p, uint8_t addr7);
/* New physical inputs for one sample period of dt_s: filter, scale, store. */
void mpu6050_sample(mpu6050_t *p, const float acc_g[3], const float gyro_dps[3], double dt_s);
int mpu6050_awake(const mpu6050_t *p);
/* raw counts for one g / one deg/s at the current full-scale settings */
double mpu6050_acc_lsb(const mpu6050_t *p);
double mpu6050_gyro_lsb(const mpu6050_t *p);

#endif
