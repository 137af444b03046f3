# mpfc exported controller. Needs a C99 compiler, libc and libm.
#   make             libmpfc.a and the example mpfc_example
#   make shared      libmpfc.so (what mpfc.deploy.load uses)
#   make run         run the example: closed_loop.csv and the timings
#   make sanitize    the example under AddressSanitizer + UndefinedBehaviorSanitizer
#
# The runtime (mpfc.c, mpfc_data.c, main.c) is strict C99: CFLAGS has -Werror -pedantic.
# The generated code (generated/*.c, CasADi's) is compiled apart with GEN_CFLAGS: it is
# machine-written straight-line code that does not pass -Wextra -pedantic -Werror (unused
# parameters and variables), and it is what decides the speed (-O2 -march=native).
# ARCH: -march=native builds for the machine that compiles; building for another target,
# set it to that target's flags (make ARCH=-march=cortex-a72) or empty (make ARCH=).
# Measured on the robot (N = 20, rti): -O3 and -O2 alike, -O1 1.35x slower; again for riccati
# (30 alternated runs: converged step 207 us at -O3, 203 us at -O2), whose
# generated code takes 46 s of CPU to compile at -O2 against 66 s at -O3: -O2.
# -fno-semantic-interposition: the objects are built -fPIC (for libmpfc.so), which otherwise
# keeps gcc from inlining the generated files' small helpers (casadi_sq, casadi_fmax,
# casadi_copy: 6 % of a converged riccati step's instructions). -fno-math-errno: libm calls
# need not set errno (nothing reads it), so gcc may inline them; NaN and inf results are
# unchanged (no -ffast-math: the failure policy checks for NaN).
# -ffp-contract=off everywhere: no fused multiply-add, so that every operation is rounded
# as in mpfc's Python controller (CasADi's virtual machine) and the inputs agree exactly.

CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2
ARCH ?= -march=native
GEN_CFLAGS ?= -O2 $(ARCH) -fno-semantic-interposition -fno-math-errno
EXACT := -ffp-contract=off
SAN := -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all -g
BUILD ?= build
SAN_GEN_CFLAGS ?= -O0
# the sanitized example's steps: the package's own default (mpfc export's --steps) unless given
STEPS ?= $(shell sed -n 's/^\#define MPFC_EXAMPLE_STEPS //p' mpfc_config.h)

GEN_SRC := $(wildcard generated/*.c)
GEN_OBJ := $(patsubst generated/%.c,$(BUILD)/gen_%.o,$(GEN_SRC))
OBJ := $(BUILD)/mpfc.o $(BUILD)/mpfc_data.o $(BUILD)/mpfc_ekf.o $(BUILD)/mpfc_ekf_data.o $(GEN_OBJ)

.PHONY: all shared run sanitize clean

all: $(BUILD)/libmpfc.a mpfc_example

shared: libmpfc.so

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/gen_%.o: generated/%.c | $(BUILD)
	$(CC) $(GEN_CFLAGS) $(EXTRA) $(EXACT) -fPIC -c $< -o $@

$(BUILD)/mpfc.o: mpfc.c mpfc.h mpfc_config.h mpfc_generated.h | $(BUILD)
	$(CC) $(CFLAGS) $(EXTRA) $(EXACT) -fPIC -c mpfc.c -o $@

$(BUILD)/mpfc_data.o: mpfc_data.c mpfc.h mpfc_config.h mpfc_generated.h | $(BUILD)
	$(CC) $(CFLAGS) $(EXTRA) $(EXACT) -fPIC -c mpfc_data.c -o $@

$(BUILD)/mpfc_ekf.o: mpfc_ekf.c mpfc_ekf.h mpfc_ekf_config.h mpfc.h mpfc_config.h mpfc_generated.h | $(BUILD)
	$(CC) $(CFLAGS) $(EXTRA) $(EXACT) -fPIC -c mpfc_ekf.c -o $@

$(BUILD)/mpfc_ekf_data.o: mpfc_ekf_data.c mpfc_ekf_config.h mpfc.h mpfc_config.h | $(BUILD)
	$(CC) $(CFLAGS) $(EXTRA) $(EXACT) -fPIC -c mpfc_ekf_data.c -o $@

$(BUILD)/libmpfc.a: $(OBJ)
	ar rcs $@ $(OBJ)

libmpfc.so: $(OBJ)
	$(CC) $(EXTRA) -shared -o $@ $(OBJ) -lm

mpfc_example: main.c mpfc.h mpfc_config.h mpfc_ekf.h mpfc_ekf_config.h $(BUILD)/libmpfc.a
	$(CC) $(CFLAGS) $(EXTRA) $(EXACT) main.c $(BUILD)/libmpfc.a -lm -o $@

run: mpfc_example
	./mpfc_example

sanitize:
	$(MAKE) BUILD=build-san EXTRA="$(SAN)" GEN_CFLAGS="$(SAN_GEN_CFLAGS)" mpfc_example_san
	ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
		./mpfc_example_san $(STEPS) sanitize.csv

mpfc_example_san: main.c mpfc.h mpfc_config.h mpfc_ekf.h mpfc_ekf_config.h $(BUILD)/libmpfc.a
	$(CC) $(CFLAGS) $(EXTRA) $(EXACT) main.c $(BUILD)/libmpfc.a -lm -o $@

clean:
	rm -rf build build-san libmpfc.so mpfc_example mpfc_example_san closed_loop.csv sanitize.csv
