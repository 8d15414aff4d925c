# The two commands of the README: `make run` and `make test`. Both build .venv first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test check soak lint venv clean browser cyclictest bench fault-table socketcan-tools test-socketcan mutation \
        arm-tools firmware-arm bench-firmware

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,export]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/abs-hil run

# Two parts, one after the other: the tests that neither run in realtime nor time anything on
# two workers (pytest-xdist), then the realtime ones alone, so that nothing else shares the
# machine with a realtime loop. Both always run; either failing fails make test. pytest's own
# JUnit XML of each is kept in test-output/ (CI reads them, as a lab's Jenkins would).
test: $(STAMP) lint browser cyclictest socketcan-tools arm-tools
	@$(BIN)/python -m pytest -m "not realtime" -n 2 --dist loadgroup --junitxml=test-output/pytest-junit-not-realtime.xml; a=$$?; \
	  $(BIN)/python -m pytest -m realtime --junitxml=test-output/pytest-junit-realtime.xml; b=$$?; \
	  exit $$(( a || b ))

# The quick inner loop: every test that neither runs in realtime nor is slow, and the lint.
check: $(STAMP) lint
	$(BIN)/python -m pytest -m "not realtime and not slow" -n 2 --dist loadgroup -p no:cacheprovider

# The 3-minute lockstep soak (make test soaks for one): the same test, the same checks.
soak: $(STAMP)
	SOAK_MINUTES=3 $(BIN)/python -m pytest tests/test_soak.py -k test_a_soak_stops_every_run -p no:cacheprovider

# Style and static checks, as python-can and cantools run them (rules in pyproject.toml).
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# Only the SocketCAN tests (vcan0, vcan1, can0 in a user-mode Linux guest where the kernel has none).
test-socketcan: $(STAMP) socketcan-tools
	$(BIN)/python -m pytest -m socketcan

# A real kernel with SocketCAN as a process (user-mode Linux, fetched into .venv/uml: see
# tests/socketcan/fetch-uml.sh for why not Debian 12's), kmod, iproute2 and can-utils as a
# third-party peer; the packages installed when we are root, as in CI. Elsewhere the tests
# use the host's own vcan0, vcan1 and can0 if it has them, and otherwise skip saying why.
socketcan-tools: $(STAMP)
	@{ command -v modprobe && command -v ip && command -v candump; } >/dev/null 2>&1 || \
	  { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq kmod iproute2 can-utils \
	   >/dev/null) || echo "kmod, iproute2 or can-utils not installed: the SocketCAN tests will skip"; }
	@[ -x $(VENV)/uml/linux.uml ] || { command -v apt-get >/dev/null 2>&1 && \
	  PATCHELF=$(BIN)/patchelf tests/socketcan/fetch-uml.sh $(VENV)/uml >/dev/null; } || \
	  echo "no user-mode Linux kernel fetched: the SocketCAN tests will skip"

# The machine's own timing floor for `abs-hil bench` (Debian rt-tests); installed when root.
cyclictest:
	@command -v cyclictest >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq rt-tests >/dev/null) || \
	  echo "cyclictest not installed: abs-hil bench reports no floor"; }

bench: $(STAMP) cyclictest
	$(BIN)/abs-hil bench --runs 30

# docs/fault-matrix.md from the figures of the last `make test` (test-output/fault_matrix.json).
fault-table: $(STAMP)
	$(BIN)/python tests/fault_table.py

# The dashboard's browser test needs Debian's Chromium; installed here when we are root
# (as in CI). Elsewhere the test skips and says why.
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) || \
	  echo "chromium not installed: the dashboard browser test will skip"; }

clean:
	rm -rf $(VENV) runs build *.egg-info mutants

# Mutation testing of the safety core with mutmut (tests/mutation_score.py has the scope);
# not part of make test. About a minute on the 2-core VM; at least 90 % killed or exit 1.
mutation: $(STAMP)
	$(BIN)/pip install --quiet -e '.[test,export,mutation]'
	@# both scores, reported apart; either below its share fails the target
	$(BIN)/python tests/mutation_score.py run; python=$$?; $(BIN)/python tests/c_mutation_score.py; c=$$?; \
	  exit $$(( python || c ))

# SIL and in-process experiment speed, and a campaign of 200 SIL runs on 1 and on 2 workers.
.PHONY: bench-sil
bench-sil: $(STAMP)
	$(BIN)/python -m sil_harness.speed_bench --runs 200

.PHONY: bench-codec c-code bench-export bench-identify
bench-codec: $(STAMP)
	$(BIN)/python -m firmware_protocol.codec_bench

# abs-hil export of the default run's folder: each format's wall time and peak memory.
bench-export: $(STAMP)
	$(BIN)/python -m abs_hil.export.bench

# abs-hil identify + rig-sim fit on 20 plants drawn at random (a new seed each time, printed;
# SEED=N for a given one), 2 of them in realtime: each parameter's worst and median error and
# how often its interval holds the truth. About an hour on the 2-core VM.
bench-identify: $(STAMP)
	$(BIN)/python -m sil_harness.identify_bench $(if $(SEED),--seed $(SEED))

# The firmware for a board (docs/firmware.md): the core and the NUCLEO-F446RE port, warnings as
# errors; prints flash and RAM. The toolchain from Debian, installed when root.
ARM_CC    := arm-none-eabi-gcc
ARM_FLAGS := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -std=c11 -Os -ffreestanding \
             -ffunction-sections -fdata-sections -Wall -Wextra -Wpedantic -Werror
FW_BUILD  := firmware/build
FW_PORT   := firmware/port/nucleo_f446re
FW_LIMITS ?=   # e.g. "--set thresholds.overspeed_rpm=60 ..." for the bring-up's lowered trip (docs/firmware.md)
FW_SRC    := firmware/core/abs_rig_fw.c firmware/codec/abs_rig.c firmware_protocol/c/abs_rig_e2e.c \
             $(FW_PORT)/main.c $(FW_PORT)/startup.c $(FW_PORT)/libc.c

arm-tools:
	@command -v $(ARM_CC) >/dev/null 2>&1 && [ -d /usr/lib/arm-none-eabi/newlib ] && command -v qemu-system-arm \
	  >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	   gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm >/dev/null) || \
	  echo "gcc-arm-none-eabi, libnewlib-arm-none-eabi or qemu-system-arm not installed: the Cortex-M tests will skip"; }

firmware-arm: $(STAMP) arm-tools
	@mkdir -p $(FW_BUILD)
	$(BIN)/python -m rig_sim.firmware_limits $(FW_LIMITS) -o $(FW_BUILD)/abs_rig_fw_limits.h
	$(ARM_CC) $(ARM_FLAGS) -Ifirmware/core -Ifirmware/codec -Ifirmware_protocol/c -I$(FW_BUILD) -I$(FW_PORT) \
	  -nostdlib -Wl,--gc-sections -T $(FW_PORT)/stm32f446re.ld -o $(FW_BUILD)/abs_rig_fw.elf $(FW_SRC) -lgcc
	arm-none-eabi-objcopy -O binary $(FW_BUILD)/abs_rig_fw.elf $(FW_BUILD)/abs_rig_fw.bin
	@arm-none-eabi-size $(FW_BUILD)/abs_rig_fw.elf | awk 'NR == 2 { printf "NUCLEO-F446RE image: flash %d bytes (text %d + data %d) of 524288, RAM %d bytes (data %d + bss %d) of 131072\n", $$1 + $$2, $$1, $$2, $$2 + $$3, $$2, $$3 }'

# The firmware core's cost per tick (docs/results.md).
bench-firmware: $(STAMP)
	$(BIN)/python -m rig_sim.firmware_bench

c-code: $(STAMP)
	$(BIN)/python -m firmware_protocol.generate_c
