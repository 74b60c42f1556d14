# hamlab firmware: the portable core built for the ATmega328P (avr) and natively (native,
# test). Run from the repository root as `make -C firmware <target>`.
#
#   make avr     build/avr/hamlab.hex, size report; fails if it does not fit the Uno
#   make native  build/native/libhamlab_fw.so, the core for the emulator and the tests
#   make test    build and run the native C unit tests of the core
#   make fuzz    build the core and a seeded fuzzer of its receive path with
#                AddressSanitizer and UndefinedBehaviorSanitizer, and run it
#                (FUZZ_SEED=1 FUZZ_FRAMES=200000 by default); any finding aborts

CORE_SRC := core/crc16.c core/cobs.c core/protocol.c core/core.c
CORE_HDR := $(wildcard core/*.h)
BUILD := build

ifeq ($(origin CC),default)
CC := gcc
endif
NATIVE_CFLAGS := -std=c99 -O2 -Wall -Wextra -Werror -pedantic -Wshadow -Wconversion -Wstrict-prototypes

SANITIZE_CFLAGS := -std=c99 -O1 -g -fno-omit-frame-pointer -Wall -Wextra -Werror -pedantic \
	-fsanitize=address,undefined -fno-sanitize-recover=all
FUZZ_SEED ?= 1
FUZZ_FRAMES ?= 200000

AVR_CC := avr-gcc
AVR_OBJCOPY := avr-objcopy
AVR_SIZE := avr-size
MCU := atmega328p
F_CPU := 16000000UL
AVR_CFLAGS := -std=c99 -Os -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Wall -Wextra -Werror \
	-ffunction-sections -fdata-sections -flto
AVR_LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections -flto

# ATmega328P: 32 KiB flash minus the 0.5 KiB Optiboot bootloader; 2 KiB SRAM, of which
# STACK_RESERVE bytes are kept free for the stack (the deepest call chain, frame
# encoding inside core_rx, uses about 250 bytes).
FLASH_MAX := 32256
RAM_MAX := 2048
STACK_RESERVE := 384

.PHONY: all avr native test fuzz clean
all: native test avr

$(BUILD)/native/libhamlab_fw.so: $(CORE_SRC) $(CORE_HDR) native/roundtrip.c
	@mkdir -p $(dir $@)
	$(CC) $(NATIVE_CFLAGS) -fPIC -shared -o $@ $(CORE_SRC) native/roundtrip.c

native: $(BUILD)/native/libhamlab_fw.so

$(BUILD)/native/test_core: $(CORE_SRC) $(CORE_HDR) tests/test_core.c
	@mkdir -p $(dir $@)
	$(CC) $(NATIVE_CFLAGS) -o $@ $(CORE_SRC) tests/test_core.c

test: $(BUILD)/native/test_core
	./$(BUILD)/native/test_core

$(BUILD)/sanitize/fuzz_core: $(CORE_SRC) $(CORE_HDR) tests/fuzz_core.c
	@mkdir -p $(dir $@)
	$(CC) $(SANITIZE_CFLAGS) -o $@ $(CORE_SRC) tests/fuzz_core.c

fuzz: $(BUILD)/sanitize/fuzz_core
	ASAN_OPTIONS=abort_on_error=1:detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1 \
		./$(BUILD)/sanitize/fuzz_core $(FUZZ_SEED) $(FUZZ_FRAMES)

$(BUILD)/avr/hamlab.elf: $(CORE_SRC) $(CORE_HDR) avr/main.c
	@mkdir -p $(dir $@)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ $(CORE_SRC) avr/main.c

$(BUILD)/avr/hamlab.hex: $(BUILD)/avr/hamlab.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

avr: $(BUILD)/avr/hamlab.hex
	@$(AVR_SIZE) --format=avr --mcu=$(MCU) $(BUILD)/avr/hamlab.elf 2>/dev/null || $(AVR_SIZE) $(BUILD)/avr/hamlab.elf
	@$(AVR_SIZE) -A $(BUILD)/avr/hamlab.elf | awk -v fmax=$(FLASH_MAX) -v rmax=$(RAM_MAX) -v res=$(STACK_RESERVE) ' \
		$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} $$1==".noinit"{n=$$2} \
		END{flash=t+d; ram=d+b+n; \
		printf "hamlab firmware: flash %d / %d bytes (%.1f%%), RAM %d / %d bytes (%.1f%%, %d kept for the stack)\n", \
			flash, fmax, 100*flash/fmax, ram, rmax, 100*ram/rmax, res; \
		if (flash > fmax) {print "error: flash use exceeds the ATmega328P (minus bootloader)"; exit 1} \
		if (ram > rmax - res) {print "error: static RAM use leaves less than the stack reserve"; exit 1}}'

clean:
	rm -rf $(BUILD)
