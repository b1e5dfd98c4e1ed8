# The C reference of the head's device side. `make test` builds with -Wall -Wextra -Werror, runs the
# unit checks and fuzz driver, then the shared device vectors (../vectors/device.json) through
# `earl-head-c --stdio`. `make size` shows what the core costs on a small target (-Os).
CC ?= cc
CFLAGS ?= -std=c99 -O2 -g
WARN = -Wall -Wextra -Werror -pedantic
BUILD ?= build
PYTHON ?= python3
CORE = proto.c head.c

all: $(BUILD)/earl-head-c

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/earl-head-c: host_main.c $(CORE) head.h proto.h | $(BUILD)
	$(CC) $(CFLAGS) $(WARN) -o $@ host_main.c $(CORE)

$(BUILD)/test_core: test_core.c $(CORE) head.h proto.h | $(BUILD)
	$(CC) $(CFLAGS) $(WARN) -o $@ test_core.c $(CORE)

SAN = -fsanitize=address,undefined -fno-sanitize-recover=all
test: $(BUILD)/earl-head-c $(BUILD)/test_core
	$(BUILD)/test_core 200000
	@if $(CC) -std=c99 -O1 -g $(SAN) $(WARN) -o $(BUILD)/test_core_san test_core.c $(CORE) 2>/dev/null; then \
	  echo "again under AddressSanitizer + UBSan:"; $(BUILD)/test_core_san 200000; \
	else echo "(no sanitizer runtime for $(CC): fuzz ran without it)"; fi
	$(PYTHON) ../vectors/run.py $(BUILD)/earl-head-c

# Code and RAM of the device core (proto.c + head.c): for this host with -Os, and for an 8-bit AVR
# (ATmega328P: 32 KiB flash, 2 KiB RAM) when avr-gcc is installed (apt-get install gcc-avr). RAM is
# sizeof(struct head) + bss + rodata (copied to RAM on AVR) + the stack (-fstack-usage, per function).
SIZE_FLAGS = -std=c99 -Os $(WARN) -ffunction-sections -fdata-sections -fstack-usage
size: | $(BUILD)
	$(CC) $(SIZE_FLAGS) -c proto.c -o $(BUILD)/proto.o
	$(CC) $(SIZE_FLAGS) -c head.c -o $(BUILD)/head.o
	size $(BUILD)/proto.o $(BUILD)/head.o
	@printf '#include "head.h"\nchar size_of_struct_head[sizeof(struct head)];\n' | $(CC) -std=c99 -I. -x c -c - -o $(BUILD)/sizeof.o && nm -S $(BUILD)/sizeof.o | grep size_of | while read a n t s; do echo "sizeof(struct head) = $$((0x$$n)) bytes"; done
	@if command -v avr-gcc >/dev/null; then \
	  mkdir -p $(BUILD)/avr && cd $(BUILD)/avr && \
	  avr-gcc -mmcu=atmega328p -ffreestanding $(SIZE_FLAGS) -I$(CURDIR) -Wl,--gc-sections -Wl,-u,main -Wl,--entry=main \
	    -nostartfiles -nostdlib $(CURDIR)/size_main.c $(addprefix $(CURDIR)/,$(CORE)) -lgcc -o earl-head.elf && \
	  echo "ATmega328P, the core linked into size_main.c (avr-gcc -Os; .text + .data = flash, .data + .bss = static RAM):" && \
	  avr-size -A earl-head.elf | grep -E '^\.(text|data|bss)' && avr-nm -S earl-head.elf | grep ' device$$' && \
	  echo "stack per function (bytes):" && cat *.su; \
	else echo "avr-gcc not installed (apt-get install gcc-avr): no 8-bit figures"; fi

clean:
	rm -rf $(BUILD)

.PHONY: all test size clean
