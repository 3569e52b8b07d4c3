# ibm - build, test and check. `make help` lists the targets.
CC      ?= cc
CXX     ?= c++
CFLAGS  ?= -O2 -g
BUILD   ?= build
PREFIX  ?= /usr/local
WARN     = -std=c99 -Wall -Wextra -pedantic -Wshadow -Wstrict-prototypes -Wmissing-prototypes
# -ffp-contract=off: no fused multiply-add, so results are the same bits on every compiler
BASE     = $(WARN) -ffp-contract=off -I.
LDLIBS   = -lm
HEADERS  = ibm.h ibm_grid.h ibm_dem.h
SANFLAGS = -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer

# cmocka: asked of pkg-config when a test is built (after `cmocka-present` ran)
CMOCKA_CFLAGS = $(shell pkg-config --cflags cmocka 2>/dev/null)
CMOCKA_LIBS   = $(or $(shell pkg-config --libs cmocka 2>/dev/null),-lcmocka)

TESTS    = $(patsubst tests/%.c,$(BUILD)/%,$(wildcard tests/test_*.c))
BENCHES  = $(patsubst bench/%.c,$(BUILD)/%,$(wildcard bench/bench_*.c))
EXAMPLES = $(patsubst examples/%.c,$(BUILD)/%,$(wildcard examples/*.c))

.PHONY: vtk-check png-check all run test test-bins check sanitize valgrind bench stress fuzz install clean help cmocka-present readme-example reproduce

all: $(EXAMPLES) $(BENCHES)

help:
	@echo "make run       build and run the main job"
	@echo "make test      build and run every cmocka test (installs libcmocka-dev when root), and vtk-check where VTK is"
	@echo "make vtk-check the runner's VTK files read by the VTK library (python3-vtk9)"
	@echo "make png-check the runner's PNG renders decoded by Pillow (python3-pil)"
	@echo "make check     compile matrix: gcc, clang, split units, IBM_STATIC, C++ at -O0 and -O2, a link without libgcc"
	@echo "make sanitize  the test suite under ASan + UBSan"
	@echo "make valgrind  the test suite under valgrind memcheck"
	@echo "make bench     build and run the benchmarks (print tables)"
	@echo "make stress    the mechanics at 1e6 agents and at extreme parameters (STRESS_N, default 1000000)"
	@echo "make reproduce run the paper's scenes (REPLICATES=$(REPLICATES), JOBS=$(JOBS); hours) and write docs/reproduction.md"
	@echo "make fuzz      each libFuzzer target for FUZZ_SECONDS (default $(FUZZ_SECONDS)) seconds"
	@echo "make install   headers and ibm.pc into PREFIX ($(PREFIX))"
	@echo "make clean     remove $(BUILD)/"

$(BUILD):
	@mkdir -p $(BUILD)

$(BUILD)/%: examples/%.c $(HEADERS) | $(BUILD)
	$(CC) $(BASE) $(CFLAGS) $< -o $@ $(LDFLAGS) $(LDLIBS)

$(BUILD)/bench_%: bench/bench_%.c $(HEADERS) | $(BUILD)
	$(CC) $(BASE) $(CFLAGS) $< -o $@ $(LDFLAGS) $(LDLIBS)

$(BUILD)/test_%: tests/test_%.c $(HEADERS) $(wildcard tests/*.h) | $(BUILD) cmocka-present
	$(CC) $(BASE) $(CFLAGS) $(CMOCKA_CFLAGS) $< -o $@ $(LDFLAGS) $(CMOCKA_LIBS) $(LDLIBS)

# the scene runner is examples/ibm.c plus its parts in examples/runner/
$(BUILD)/ibm: $(wildcard examples/runner/*.h)
$(BUILD)/test_runner: $(wildcard examples/runner/*.h)

run: $(BUILD)/ibm
	./$(BUILD)/ibm run scenes/default.ini --out out/default

# the paper's figures (tools/reproduce.py: python3's standard library; plots with gnuplot
# where installed). Long: not part of `make test`. REPRODUCE_ARGS=--reuse keeps finished runs.
REPLICATES ?= 5
JOBS ?= 2
reproduce: $(BUILD)/ibm
	python3 tools/reproduce.py --replicates $(REPLICATES) --jobs $(JOBS) $(REPRODUCE_ARGS)

cmocka-present:
	@sh tests/need_cmocka.sh

# The README's embedding example, compiled and run exactly as printed.
$(BUILD)/readme_example: README.md $(HEADERS) | $(BUILD)
	@awk '/^```c$$/{on=1;next} /^```$$/{if(on){exit}} on' README.md > $(BUILD)/readme_example.c
	$(CC) $(BASE) $(CFLAGS) $(BUILD)/readme_example.c -o $@ $(LDFLAGS) $(LDLIBS)

# The complete examples of the headers' manuals, likewise:
# the lines from the example's #define IBM_IMPLEMENTATION to its closing brace.
$(BUILD)/manual_%: %.h $(HEADERS) | $(BUILD)
	@awk '/A COMPLETE EXAMPLE/{arm=1} arm && /^       #define IBM_IMPLEMENTATION/{on=1} on{print} on && /^       }$$/{exit}' $< | sed 's/^       //' > $@.c
	$(CC) $(BASE) $(CFLAGS) $@.c -o $@ $(LDFLAGS) $(LDLIBS)

readme-example: $(BUILD)/readme_example $(BUILD)/manual_ibm $(BUILD)/manual_ibm_grid $(BUILD)/manual_ibm_dem
	@./$(BUILD)/readme_example > $(BUILD)/readme_example.out && echo "README example: ran"
	@for m in ibm ibm_grid ibm_dem; do ./$(BUILD)/manual_$$m > $(BUILD)/manual_$$m.out || { echo "the example of $$m.h failed"; exit 1; }; done; \
	echo "the examples of ibm.h, ibm_grid.h and ibm_dem.h: ran"

# The programs are compiled in parallel (TEST_JOBS, default the number of
# cores; a `make -jN test` keeps its own jobs; the slowest first), then run
# one after the other.
TEST_JOBS ?= $(shell nproc 2>/dev/null || echo 1)
TEST_BINS = $(BUILD)/ibm $(BUILD)/test_dem $(BUILD)/manual_ibm_dem $(filter-out $(BUILD)/test_dem,$(TESTS)) \
            $(BUILD)/readme_example $(BUILD)/manual_ibm $(BUILD)/manual_ibm_grid
# (a recipe of its own, so that an up-to-date build prints nothing)
test-bins: $(TEST_BINS)
	@:
test:
	@$(MAKE) --no-print-directory $(if $(filter -j%,$(MAKEFLAGS)),,-j$(TEST_JOBS)) test-bins
	@$(MAKE) --no-print-directory readme-example
	@fail=0; for t in $(TESTS); do ./$$t || fail=1; done; \
	if [ $$fail -ne 0 ]; then echo "SOME TESTS FAILED"; exit 1; fi; echo "all test programs passed"
	@if $(VTK_PYTHON) -c "import vtk" 2>/dev/null; then $(MAKE) -s vtk-check; \
	else echo "vtk-check skipped: no VTK for $(VTK_PYTHON) (apt-get install python3-vtk9; CI installs it)"; fi
	@if $(VTK_PYTHON) -c "import PIL" 2>/dev/null; then $(MAKE) -s png-check; \
	else echo "png-check skipped: no Pillow for $(VTK_PYTHON) (apt-get install python3-pil; CI installs it)"; fi

# The runner's .vtp, .vti and .pvd files read by the VTK library itself
# (Debian's python3-vtk9), against the LAMMPS dump and stats.csv: the tiny
# scene with the solver, and the default scene's first 150 steps (at step 150 an
# EPS particle lies 76 nm below the substratum: the fields must hold it too).
VTK_PYTHON ?= /usr/bin/python3
vtk-check: $(BUILD)/ibm
	@rm -rf $(BUILD)/vtk_check && mkdir -p $(BUILD)/vtk_check
	@./$(BUILD)/ibm run tests/scenes/tiny.ini --out $(BUILD)/vtk_check/tiny --quiet --set grid.mode=solve
	@./$(BUILD)/ibm run scenes/default.ini --out $(BUILD)/vtk_check/default --quiet --set run.stop_time=150000 --set output.every=10
	@$(VTK_PYTHON) tests/vtk_readback.py $(BUILD)/vtk_check/tiny
	@$(VTK_PYTHON) tests/vtk_readback.py $(BUILD)/vtk_check/default

# The runner's PNG renders decoded by Pillow (Debian's python3-pil): CRCs,
# the zlib stream, the size, the header band, each group's colour in the top
# view; the default scene (blue HET, grey EPS) and Fig. 3's (red AOB, green NOB).
png-check: $(BUILD)/ibm
	@rm -rf $(BUILD)/png_check && mkdir -p $(BUILD)/png_check
	@./$(BUILD)/ibm run scenes/default.ini --out $(BUILD)/png_check/default --quiet --set run.stop_time=150000 --set output.every=25
	@./$(BUILD)/ibm run scenes/fig3.ini --out $(BUILD)/png_check/fig3 --quiet --set run.stop_time=150000 --set output.every=50
	@$(VTK_PYTHON) tests/png_readback.py $(BUILD)/png_check/default
	@$(VTK_PYTHON) tests/png_readback.py $(BUILD)/png_check/fig3

sanitize:
	$(MAKE) --no-print-directory test BUILD=build/sanitize CFLAGS="$(SANFLAGS)" LDFLAGS="$(SANFLAGS)"

valgrind: $(BUILD)/ibm $(TESTS)
	@fail=0; for t in $(TESTS); do \
	  valgrind -q --error-exitcode=99 --leak-check=full ./$$t >/dev/null 2>$(BUILD)/vg.log || { cat $(BUILD)/vg.log; echo "valgrind: $$t failed"; fail=1; }; \
	done; [ $$fail -eq 0 ] && echo "valgrind: all clean"

# The mechanics at STRESS_N agents and at the limits of the runner's keys:
# each case runs stably or is refused with a message (tests/stress.c).
STRESS_N ?= 1000000
$(BUILD)/stress: tests/stress.c $(HEADERS) | $(BUILD)
	$(CC) $(BASE) $(CFLAGS) $< -o $@ $(LDFLAGS) $(LDLIBS)

stress: $(BUILD)/stress
	./$(BUILD)/stress $(STRESS_N)

bench: $(BENCHES)
	@for b in $(BENCHES); do echo "== $$b"; ./$$b || exit 1; done

# ---- fuzzing (clang's libFuzzer; Debian: clang and libclang-rt-14-dev) ------
FUZZ_SECONDS ?= 10
FUZZ_CC ?= clang
FUZZERS = $(patsubst tests/fuzz/fuzz_%.c,$(BUILD)/fuzz_%,$(wildcard tests/fuzz/fuzz_*.c))
FUZZFLAGS = -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all

$(BUILD)/fuzz_%: tests/fuzz/fuzz_%.c $(HEADERS) $(wildcard examples/runner/*.h) | $(BUILD)
	$(FUZZ_CC) $(BASE) $(FUZZFLAGS) $< -o $@ $(LDLIBS)

# Runs each target on a copy of its seed corpus (the repository's stays as it is).
# The targets' own stderr is closed (the scene parser reports every bad input);
# sanitizer reports go to $(BUILD)/sanitizer_NAME.*, libFuzzer's to $(BUILD)/fuzz_NAME.log.
fuzz: $(FUZZERS)
	@set -e; for f in $(FUZZERS); do name=$${f##*/fuzz_}; dir=$(BUILD)/corpus_$$name; \
	  mkdir -p $$dir; cp tests/fuzz/corpus_$$name/* $$dir/ 2>/dev/null || true; \
	  echo "== fuzz $$name for $(FUZZ_SECONDS) s"; \
	  ASAN_OPTIONS=log_path=$(BUILD)/sanitizer_$$name UBSAN_OPTIONS=log_path=$(BUILD)/sanitizer_$$name \
	  ./$$f -max_total_time=$(FUZZ_SECONDS) -print_final_stats=1 -close_fd_mask=2 -artifact_prefix=$(BUILD)/crash_$$name- $$dir 2>$(BUILD)/fuzz_$$name.log \
	    || { tail -40 $(BUILD)/fuzz_$$name.log; cat $(BUILD)/sanitizer_$$name* 2>/dev/null | head -60; echo "fuzz $$name: FAILED (artifact in $(BUILD)/)"; exit 1; }; \
	  grep -E "stat::number_of_executed_units|stat::peak_rss_mb" $(BUILD)/fuzz_$$name.log; \
	done

# ---- compile matrix ---------------------------------------------------------
# The C++ unit at -O0 and -O2: some warnings (-Wmaybe-uninitialized) come
# only from the optimiser
CHECK_CCS ?= gcc clang
check:
	@set -e; mkdir -p $(BUILD)/check; for cc in $(CHECK_CCS); do \
	  echo "check: $$cc all headers in one unit"; \
	  $$cc $(BASE) -Werror -O1 tests/check/all.c -o $(BUILD)/check/all_$$cc $(LDLIBS); ./$(BUILD)/check/all_$$cc; \
	  for simd in IBM_DEM_NO_AVX512 IBM_DEM_NO_AVX; do echo "check: $$cc all headers with -D$$simd"; \
	    $$cc $(BASE) -Werror -O1 -D$$simd tests/check/all.c -o $(BUILD)/check/all_$${cc}_$$simd $(LDLIBS); ./$(BUILD)/check/all_$${cc}_$$simd; done; \
	  echo "check: $$cc declarations and implementation in two units"; \
	  $$cc $(BASE) -Werror -O1 tests/check/decl.c tests/check/impl.c -o $(BUILD)/check/split_$$cc $(LDLIBS); ./$(BUILD)/check/split_$$cc; \
	  echo "check: $$cc IBM_STATIC in two units of one program"; \
	  $$cc $(BASE) -Werror -O1 tests/check/static_a.c tests/check/static_b.c -o $(BUILD)/check/static_$$cc $(LDLIBS); ./$(BUILD)/check/static_$$cc; \
	  echo "check: $$cc links with libc and libm alone (-nodefaultlibs -lc -lm: no libgcc)"; \
	  $$cc $(BASE) -Werror -O1 tests/check/nolibgcc.c -o $(BUILD)/check/nolibgcc_$$cc -nodefaultlibs -lc -lm; ./$(BUILD)/check/nolibgcc_$$cc; \
	  echo "check: $$cc refuses IBM_MALLOC without IBM_FREE"; \
	  if $$cc $(BASE) -DIBM_MALLOC=malloc -c tests/check/impl.c -o $(BUILD)/check/bad.o 2>/dev/null; then echo "IBM_MALLOC alone compiled"; exit 1; fi; \
	done; \
	for h in $(HEADERS); do for opt in -O0 -O2; do echo "check: g++ -std=c++11 $$opt $$h"; \
	  g++ -std=c++11 $$opt -Wall -Wextra -Werror -I. -DHEADER="\"$$h\"" -x c++ tests/check/cpp.cc -o $(BUILD)/check/cpp $(LDLIBS); ./$(BUILD)/check/cpp; \
	done; done; echo "check: all passed"

install:
	install -d $(DESTDIR)$(PREFIX)/include $(DESTDIR)$(PREFIX)/lib/pkgconfig
	install -m 644 $(HEADERS) $(DESTDIR)$(PREFIX)/include/
	sed -e 's|@PREFIX@|$(PREFIX)|' -e "s|@VERSION@|$$(sed -n 's/^#define IBM_VERSION_STRING "\(.*\)"/\1/p' ibm.h)|" ibm.pc.in > $(DESTDIR)$(PREFIX)/lib/pkgconfig/ibm.pc

clean:
	rm -rf $(BUILD) build
