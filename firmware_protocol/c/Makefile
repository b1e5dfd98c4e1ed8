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

test: $(BUILD)/earl-head-c $(BUILD)/test_core
	$(BUILD)/test_core 200000
	$(PYTHON) ../vectors/run.py $(BUILD)/earl-head-c

size: | $(BUILD)
	$(CC) -std=c99 -Os $(WARN) -ffunction-sections -fdata-sections -c proto.c -o $(BUILD)/proto.o
	$(CC) -std=c99 -Os $(WARN) -ffunction-sections -fdata-sections -c head.c -o $(BUILD)/head.o
	size $(BUILD)/proto.o $(BUILD)/head.o
	@echo "sizeof(struct head) = RAM of one device:"; printf '#include "head.h"\n#include <stdio.h>\nint main(void){printf("%%zu bytes\\n", sizeof(struct head));return 0;}\n' | $(CC) -std=c99 -I. -x c - -o $(BUILD)/sizeof && $(BUILD)/sizeof

clean:
	rm -rf $(BUILD)

.PHONY: all test size clean
