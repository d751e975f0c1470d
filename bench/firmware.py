"""Benchmark of the firmware export of one gain table on this machine.

Runs ``lowg firmware`` on the table (a nightly's deployed gains.json by default) in a fresh
process, then ``make test`` in the folder, and times the C step function: a harness built
with the folder's flags (-std=c99 -O2, double and -DLOWG_FLOAT) loads every golden
vector's inputs into memory and runs lowg_step over all of them, the best of ``REPEATS``
passes, in ns per sample, beside the 1 ms control period. Printed: the export's wall time,
the folder's size, the vectors and samples, make test's summary lines (double: agreement
with the simulator; float: the largest voltage difference from it) and the step times.
Run from the repository root after ``lowg nightly`` (or give ``--gains``)::

    .venv/bin/python bench/firmware.py [--gains runs/deployed/gains.json] [--json]
"""

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPEATS = 5
HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "lowg_controller.h"

/* argv: vector files. Loads the inputs, then times lowg_step over all of them. */
int main(int argc, char **argv)
{
    long total = 0, n[64], learn[64], k;
    double mass[64], u0[64], *in[64];
    double best = 1e30, sink = 0.0;
    int v, rep;
    for (v = 1; v < argc && v <= 64; v++) {
        char line[1024];
        FILE *f = fopen(argv[v], "r");
        long cap = 1 << 14;
        in[v - 1] = malloc(5 * cap * sizeof(double));
        n[v - 1] = 0;
        while (fgets(line, sizeof line, f)) {
            char *p = line;
            if (line[0] == '#') {
                if (!strncmp(line, "# mass_kg ", 10)) mass[v - 1] = strtod(line + 10, NULL);
                if (!strncmp(line, "# start_voltage_v ", 18)) u0[v - 1] = strtod(line + 18, NULL);
                if (!strncmp(line, "# learning_from_sample ", 23))
                    learn[v - 1] = strtol(line + 23, NULL, 10);
                continue;
            }
            if (line[0] < '-' || line[0] > '9') continue;  /* the column names */
            if (n[v - 1] == cap) {
                cap *= 2;
                in[v - 1] = realloc(in[v - 1], 5 * cap * sizeof(double));
            }
            for (k = 0; k < 5; k++) {  /* the inputs: the first five columns */
                in[v - 1][5 * n[v - 1] + k] = strtod(p, &p);
                p++;
            }
            n[v - 1]++;
        }
        fclose(f);
        total += n[v - 1];
    }
    for (rep = 0; rep < %(repeats)d; rep++) {
        struct timespec t0, t1;
        double s;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (v = 0; v < argc - 1; v++) {
            lowg_state st;
            lowg_reset(&st, (LOWG_REAL)mass[v], (LOWG_REAL)u0[v]);
            for (k = 0; k < n[v]; k++) {
                const double *x = &in[v][5 * k];
                if (k == learn[v]) lowg_start_learning(&st);
                sink += (double)lowg_step(&st, (LOWG_REAL)x[0], (LOWG_REAL)x[1],
                                          (LOWG_REAL)x[2], (LOWG_REAL)x[3], (LOWG_REAL)x[4]);
            }
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        s = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
        if (s < best) best = s;
    }
    printf("%%ld %%.6g %%.17g\n", total, best / (double)total * 1e9, sink);
    return 0;
}
"""


def step_ns(folder: Path, flags: list[str], exe: Path) -> tuple[int, float]:
    """(samples per pass, best ns per lowg_step) of the harness built with ``flags``."""
    src = exe.with_suffix(".c")
    src.write_text(HARNESS % {"repeats": REPEATS})
    law = sorted(str(p) for p in folder.glob("lowg_*.c"))  # the controller and its observer
    subprocess.run(["cc", "-std=c99", "-O2", *flags, "-I", str(folder), str(src), *law,
                    "-o", str(exe), "-lm"], check=True)
    vectors = sorted(str(p) for p in (folder / "vectors").glob("*.csv"))
    out = subprocess.run([str(exe), *vectors], capture_output=True, text=True,
                         check=True).stdout.split()
    return int(out[0]), float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", default="runs/deployed/gains.json", type=Path)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if not args.gains.is_file():
        sys.exit(f"{args.gains}: no gain table (run lowg nightly first, or give --gains)")
    with tempfile.TemporaryDirectory(prefix="lowg-bench-") as tmp:
        folder = Path(tmp) / "firmware"
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "lowg", "firmware", "--gains",
                              str(args.gains), "--out", str(folder)], capture_output=True,
                             text=True)
        export_s = time.perf_counter() - t0
        if run.returncode != 0:
            sys.exit(run.stderr.strip())
        test = subprocess.run(["make", "-s", "-C", str(folder), "test"], capture_output=True,
                              text=True)
        summary = [line for line in test.stdout.splitlines()
                   if re.match(r"(double|float): (\d+ passed|largest)", line)]
        size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
        samples, double_ns = step_ns(folder, [], Path(tmp) / "step_double")
        _, float_ns = step_ns(folder, ["-DLOWG_FLOAT"], Path(tmp) / "step_float")
    doc = json.loads(args.gains.read_text())
    out = {"gains": str(args.gains), "rig_id": doc["rig_id"], "run_id": doc["run_id"],
           "rows": len(doc["rows"]), "export_wall_s": round(export_s, 2),
           "folder_bytes": size, "samples": samples, "make_test_exit": test.returncode,
           "make_test": summary, "step_ns_double": double_ns, "step_ns_float": float_ns,
           "period_ns": doc["controller"]["sample_time_s"] * 1e9}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"lowg firmware on {args.gains} (rig {out['rig_id']}, run {out['run_id']}, "
          f"{out['rows']} rows): {export_s:.1f} s wall, {size / 1e6:.1f} MB, "
          f"{samples} samples of golden vectors")
    print(f"make test (exit {test.returncode}):")
    for line in summary:
        print(f"  {line}")
    for name, ns in (("double", double_ns), ("float", float_ns)):
        print(f"lowg_step, {name}, -O2: {ns:.0f} ns per sample, "
              f"{ns / out['period_ns']:.2%} of the {out['period_ns'] / 1e6:g} ms period")


if __name__ == "__main__":
    main()
