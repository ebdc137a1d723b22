/* The virtual MPU6050 (see mpu6050.h). The TWI side follows simavr's I2C
 * slave convention (its parts/i2c_eeprom): START with our address is acked,
 * the first written byte sets the register pointer, later ones write
 * registers, each READ returns the register at the pointer and advances it. */
#include "mpu6050.h"

#include <math.h>
#include <string.h>

#include "avr_twi.h"

/* DLPF_CFG 0..7: accelerometer and gyro bandwidths, Hz (datasheet table) */
static const double ACC_BW[8] = {260, 184, 94, 44, 21, 10, 5, 260};
static const double GYRO_BW[8] = {256, 188, 98, 42, 20, 10, 5, 256};

static void twi_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    mpu6050_t *p = (mpu6050_t *)param;
    avr_twi_msg_irq_t v;
    v.u.v = value;
    if (v.u.twi.msg & TWI_COND_STOP) {
        p->selected = 0;
        p->index = 0;
    }
    if (v.u.twi.msg & TWI_COND_START) {
        p->selected = 0;
        p->index = 0;
        if ((v.u.twi.addr >> 1) == p->addr) {
            p->selected = v.u.twi.addr;
            avr_raise_irq(p->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_ACK, p->selected, 1));
        }
    }
    if (!p->selected) return;
    if (v.u.twi.msg & TWI_COND_WRITE) {
        avr_raise_irq(p->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_ACK, p->selected, 1));
        if (p->index == 0) {
            p->reg_ptr = v.u.twi.data & 0x7f;
        } else {
            uint8_t r = p->reg_ptr;
            if (r == MPU_PWR_MGMT_1 && (v.u.twi.data & 0x80)) {
                memset(p->reg, 0, sizeof p->reg); /* DEVICE_RESET */
                p->reg[MPU_PWR_MGMT_1] = 0x40;
                p->reg[MPU_WHO_AM_I] = 0x68;
            } else if (r != MPU_WHO_AM_I && !(r >= MPU_ACCEL_XOUT_H && r < MPU_ACCEL_XOUT_H + 14)) {
                p->reg[r] = v.u.twi.data;
            }
            p->reg_ptr = (uint8_t)((r + 1) & 0x7f);
        }
        p->index++;
    }
    if (v.u.twi.msg & TWI_COND_READ) {
        uint8_t data = p->reg[p->reg_ptr];
        p->reg_ptr = (uint8_t)((p->reg_ptr + 1) & 0x7f);
        p->bytes_read++;
        avr_raise_irq(p->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_READ, p->selected, data));
    }
}

static const char *irq_names[2] = {
    [TWI_IRQ_INPUT] = "8>mpu6050.out",
    [TWI_IRQ_OUTPUT] = "32<mpu6050.in",
};

void mpu6050_init(avr_t *avr, mpu6050_t *p, uint8_t addr7) {
    memset(p, 0, sizeof *p);
    p->addr = addr7;
    p->reg[MPU_PWR_MGMT_1] = 0x40; /* SLEEP after power-up */
    p->reg[MPU_WHO_AM_I] = 0x68;
    p->irq = avr_alloc_irq(&avr->irq_pool, 0, 2, irq_names);
    avr_irq_register_notify(p->irq + TWI_IRQ_OUTPUT, twi_hook, p);
    avr_connect_irq(p->irq + TWI_IRQ_INPUT,
                    avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT));
    avr_connect_irq(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT),
                    p->irq + TWI_IRQ_OUTPUT);
}

int mpu6050_awake(const mpu6050_t *p) { return !(p->reg[MPU_PWR_MGMT_1] & 0x40); }

double mpu6050_acc_lsb(const mpu6050_t *p) {
    return 16384.0 / (double)(1 << ((p->reg[MPU_ACCEL_CONFIG] >> 3) & 3));
}
double mpu6050_gyro_lsb(const mpu6050_t *p) {
    return 131.0 / (double)(1 << ((p->reg[MPU_GYRO_CONFIG] >> 3) & 3));
}

static void put16(mpu6050_t *p, uint8_t r, double counts) {
    long v = lround(counts);
    if (v > 32767) v = 32767;
    if (v < -32768) v = -32768;
    uint16_t u = (uint16_t)(int16_t)v;
    p->reg[r] = (uint8_t)(u >> 8);
    p->reg[r + 1] = (uint8_t)(u & 0xff);
}

void mpu6050_sample(mpu6050_t *p, const float acc_g[3], const float gyro_dps[3], double dt_s) {
    int cfg = p->reg[MPU_CONFIG] & 7;
    double aa = dt_s / (dt_s + 1.0 / (2 * M_PI * ACC_BW[cfg]));
    double ag = dt_s / (dt_s + 1.0 / (2 * M_PI * GYRO_BW[cfg]));
    for (int i = 0; i < 3; i++) {
        p->acc_f[i] += aa * (acc_g[i] - p->acc_f[i]);
        p->gyro_f[i] += ag * (gyro_dps[i] - p->gyro_f[i]);
    }
    if (!mpu6050_awake(p)) {
        memset(p->reg + MPU_ACCEL_XOUT_H, 0, 14);
        return;
    }
    double al = mpu6050_acc_lsb(p), gl = mpu6050_gyro_lsb(p);
    for (int i = 0; i < 3; i++) {
        put16(p, (uint8_t)(MPU_ACCEL_XOUT_H + 2 * i), p->acc_f[i] * al);
        put16(p, (uint8_t)(MPU_ACCEL_XOUT_H + 8 + 2 * i), p->gyro_f[i] * gl);
    }
    put16(p, MPU_ACCEL_XOUT_H + 6, (25.0 - 36.53) * 340.0); /* TEMP_OUT at 25 degC */
}
