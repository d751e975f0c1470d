# Builds the reference controller against this table's gains.h, in double and in float,
# and replays the golden vectors (vectors/*.csv) through each:
#   make test    (needs a C99 compiler and libm; CC=... to choose it)
# Both builds must stay stable over every vector (outputs finite, the voltage within its
# limit, the gains within their bounds). The double build must also reproduce lowg's
# simulator within DOUBLE_REL_TOL of each output's largest magnitude over the trace (it
# does to the last bit with gcc on x86-64); the float build's difference from it is
# measured and printed, not judged (docs/controller.md in lowg: the figures).
STRICT = -std=c99 -Wall -Wextra -Werror -pedantic -Wfloat-conversion -Wdouble-promotion
CFLAGS = -O2
DOUBLE_REL_TOL = 1e-9
SOURCES = lowg_controller.c lowg_observer.c test_vectors.c
HEADERS = gains.h lowg_controller.h lowg_observer.h

test: test_double test_float
	./test_double double $(DOUBLE_REL_TOL) vectors/*.csv
	./test_float float - vectors/*.csv

test_double: $(SOURCES) $(HEADERS)
	$(CC) $(STRICT) $(CFLAGS) -o $@ $(SOURCES) -lm

test_float: $(SOURCES) $(HEADERS)
	$(CC) $(STRICT) $(CFLAGS) -DLOWG_FLOAT -o $@ $(SOURCES) -lm

clean:
	rm -f test_double test_float

.PHONY: test clean
