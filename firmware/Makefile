# Host builds of the firmware core (the dsPIC build is MPLAB X / XC16, see README.md).
#   make            warnings-as-errors build of the core, the port (against hal/ stubs), the tests
#   make test       unit tests (with the shared test vectors) and the port test, plain and
#                   authenticated (built with the test key of test_vectors/key.txt)
#   make sanitize   the same plus the decoder fuzz (>= 10^6 frames per mode) under ASan + UBSan
#   make lib        the shared library the Python emulator loads (setup.py builds it too)
CC ?= gcc
CSTD = -std=c99 -pedantic
WARN = -Wall -Wextra -Werror -Wshadow -Wstrict-prototypes -Wmissing-prototypes
OPT ?= -O2
CFLAGS_ALL = $(CSTD) $(WARN) $(OPT) -Icore
PORT_INC = -Ihal -Iport -Iport/dspic30f6014
SAN = -O1 -g -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all
BUILD = build
VECTORS = test_vectors
FUZZ_FRAMES ?= 1200000

CORE = core/fishcore.c
PORT = port/dspic30f6014/hal.c port/dspic30f6014/app.c hal/stub_sfr.c

# the authenticated build of the port, with the (public) test key as its robot_key.h
TESTKEY = $(BUILD)/testkey
AUTH = -DFISH_AUTHENTICATED -I$(TESTKEY)

.PHONY: all test sanitize lib clean
all: $(BUILD)/test_core $(BUILD)/test_port $(BUILD)/test_port_auth $(BUILD)/fuzz_decoder $(BUILD)/main_host.o

$(BUILD):
	mkdir -p $(BUILD)

$(TESTKEY)/robot_key.h: $(VECTORS)/key.txt | $(BUILD)
	mkdir -p $(TESTKEY)
	printf '#define FISH_LINK_KEY_INIT { %s }\n' "$$(grep -v '^#' $< | tr -d '[:space:]' | sed 's/../0x&u, /g; s/, $$//')" > $@

$(BUILD)/test_core: tests/test_core.c $(CORE) core/fishcore.h | $(BUILD)
	$(CC) $(CFLAGS_ALL) -o $@ tests/test_core.c $(CORE) -lm

$(BUILD)/test_port: tests/test_port.c $(CORE) $(PORT) | $(BUILD)
	$(CC) $(CFLAGS_ALL) $(PORT_INC) -o $@ tests/test_port.c $(CORE) $(PORT) -lm

$(BUILD)/test_port_auth: tests/test_port.c $(CORE) $(PORT) $(TESTKEY)/robot_key.h | $(BUILD)
	$(CC) $(CFLAGS_ALL) $(PORT_INC) $(AUTH) -o $@ tests/test_port.c $(CORE) $(PORT) -lm

$(BUILD)/fuzz_decoder: tests/fuzz_decoder.c $(CORE) | $(BUILD)
	$(CC) $(CFLAGS_ALL) -o $@ tests/fuzz_decoder.c $(CORE) -lm

# main.c has the target's configuration bits and endless loop: compiled, not run, on the host
$(BUILD)/main_host.o: port/dspic30f6014/main.c | $(BUILD)
	$(CC) $(CFLAGS_ALL) $(PORT_INC) -c -o $@ $<

test: $(BUILD)/test_core $(BUILD)/test_port $(BUILD)/test_port_auth
	$(BUILD)/test_core $(VECTORS)
	$(BUILD)/test_port
	$(BUILD)/test_port_auth

sanitize: $(TESTKEY)/robot_key.h | $(BUILD)
	$(CC) $(CSTD) $(WARN) $(SAN) -Icore -o $(BUILD)/test_core_san tests/test_core.c $(CORE) -lm
	$(CC) $(CSTD) $(WARN) $(SAN) -Icore $(PORT_INC) -o $(BUILD)/test_port_san tests/test_port.c $(CORE) $(PORT) -lm
	$(CC) $(CSTD) $(WARN) $(SAN) -Icore $(PORT_INC) $(AUTH) -o $(BUILD)/test_port_auth_san tests/test_port.c \
		$(CORE) $(PORT) -lm
	$(CC) $(CSTD) $(WARN) $(SAN) -Icore -o $(BUILD)/fuzz_decoder_san tests/fuzz_decoder.c $(CORE) -lm
	$(BUILD)/test_core_san $(VECTORS)
	$(BUILD)/test_port_san
	$(BUILD)/test_port_auth_san
	$(BUILD)/fuzz_decoder_san $(FUZZ_FRAMES)

lib: | $(BUILD)
	$(CC) $(CFLAGS_ALL) -fPIC -shared -o $(BUILD)/libfishcore.so $(CORE) -lm

clean:
	rm -rf $(BUILD)
