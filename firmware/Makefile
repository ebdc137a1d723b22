# twip firmware: the TWIP/1 link library, its host test, and the reference sketch.
#   make host-test   g++ build of the library + the shared vectors test
#   make sketch      avr-gcc build of twip_robot.ino for the ATmega328P (Nano), with its size
#   make fil         the firmware-in-the-loop harness (fil/): libsimavr, an MPU6050 on TWI,
#                    lockstep with the simulator's physics (twip-sim serve --firmware ELF)
# Needs: g++; gcc-avr, avr-libc, arduino-core-avr (Debian) for the sketch; gcc,
# libsimavr-dev and pkg-config for the harness.

ARDUINO ?= /usr/share/arduino/hardware/arduino/avr
MCU ?= atmega328p
F_CPU ?= 16000000L
BAUD ?= 9600# the sketch's link speed (a different BAUD needs its own BUILD folder)
BUILD ?= build
CORE := $(ARDUINO)/cores/arduino
VARIANT := $(ARDUINO)/variants/eightanaloginputs
WIRE := $(ARDUINO)/libraries/Wire/src

AVR_FLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_NANO -DARDUINO_ARCH_AVR \
	-Os -ffunction-sections -fdata-sections -Wall -I$(CORE) -I$(VARIANT) -I$(WIRE) \
	-I$(WIRE)/utility -Itwip_link
AVR_CFLAGS := $(AVR_FLAGS) -std=gnu11
# DECIMAL_DIG: Debian's core (WString.cpp) expects it from a newer float.h than avr-libc's
AVR_CXXFLAGS := $(AVR_FLAGS) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -fpermissive \
	-DDECIMAL_DIG=17

CORE_C := $(wildcard $(CORE)/*.c) $(WIRE)/utility/twi.c
CORE_CXX := $(wildcard $(CORE)/*.cpp) $(WIRE)/Wire.cpp
CORE_OBJ := $(patsubst %,$(BUILD)/core/%.o,$(notdir $(CORE_C) $(CORE_CXX)))

.PHONY: host-test sketch fil sim-demo clean

# libsimavr's flags from pkg-config; Debian's simavr.pc names libelf (libelf-dev) as a
# private requirement, so without that package pkg-config fails: fall back to its paths
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)

fil: $(BUILD)/twip_fil
$(BUILD)/twip_fil: fil/twip_fil.c fil/mpu6050.c fil/mpu6050.h
	@mkdir -p $(BUILD)
	gcc -std=gnu11 -O2 -Wall -Wextra -Werror -Ifil $(SIMAVR_CFLAGS) -o $@ fil/twip_fil.c \
		fil/mpu6050.c $(SIMAVR_LIBS) -lm

# a bare-metal TWIP/1 demo for simavr (see sim_demo/simavr_bridge.py)
sim-demo: $(BUILD)/uart_demo.elf
$(BUILD)/uart_demo.elf: sim_demo/uart_demo.c twip_link/twip_link.c twip_link/twip_link.h
	@mkdir -p $(BUILD)
	avr-gcc -mmcu=$(MCU) -DF_CPU=16000000UL -Os -Wall -Itwip_link -o $@ sim_demo/uart_demo.c \
		twip_link/twip_link.c
	avr-size $@
host-test: $(BUILD)/host_test
	$(BUILD)/host_test test/vectors.tsv

$(BUILD)/host_test: twip_link/twip_link.c twip_link/twip_link.h test/test_twip_link.c
	@mkdir -p $(BUILD)
	g++ -x c++ -std=c++11 -Wall -Wextra -Werror -O2 -o $@ twip_link/twip_link.c test/test_twip_link.c

sketch: $(BUILD)/twip_robot.elf
	avr-size -C --mcu=$(MCU) $< || avr-size $<

$(BUILD)/core/%.c.o: $(CORE)/%.c
	@mkdir -p $(dir $@)
	avr-gcc $(AVR_CFLAGS) -c $< -o $@
$(BUILD)/core/twi.c.o: $(WIRE)/utility/twi.c
	@mkdir -p $(dir $@)
	avr-gcc $(AVR_CFLAGS) -c $< -o $@
$(BUILD)/core/%.cpp.o: $(CORE)/%.cpp
	@mkdir -p $(dir $@)
	avr-g++ $(AVR_CXXFLAGS) -c $< -o $@
$(BUILD)/core/Wire.cpp.o: $(WIRE)/Wire.cpp
	@mkdir -p $(dir $@)
	avr-g++ $(AVR_CXXFLAGS) -c $< -o $@
$(BUILD)/twip_link.o: twip_link/twip_link.c twip_link/twip_link.h
	@mkdir -p $(BUILD)
	avr-gcc $(AVR_CFLAGS) -c $< -o $@
$(BUILD)/twip_robot.o: twip_robot/twip_robot.ino twip_link/twip_link.h
	@mkdir -p $(BUILD)
	avr-g++ $(AVR_CXXFLAGS) -DBAUD=$(BAUD) -x c++ -c $< -o $@

$(BUILD)/twip_robot.elf: $(BUILD)/twip_robot.o $(BUILD)/twip_link.o $(CORE_OBJ)
	avr-gcc -mmcu=$(MCU) -Os -Wl,--gc-sections -o $@ $^ -lm

clean:
	rm -rf $(BUILD)
