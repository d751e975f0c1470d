/* test_vectors.c: replays lowg's golden vectors through lowg_step and compares.
 *
 *   test_vectors NAME REL_TOL VECTOR.csv...
 *
 * Each vector is one closed-loop run of lowg's simulator at one load: its per-sample
 * inputs (measured tension, measured load acceleration, reference, measured current and
 * drum angle) and what the
 * simulator's controller computed (the voltage and the three gains). The controller is
 * reset to the vector's load and start voltage, learns from the vector's learning sample
 * on, and is fed the inputs. A vector passes when the controller stays stable over it
 * (every output finite, the voltage within +-LOWG_VOLTAGE_LIMIT_V, every gain within its
 * row's bounds) and, unless REL_TOL is "-", every output's largest difference from the
 * simulator's over the whole trace is at most REL_TOL times that output's largest
 * magnitude in the trace. Prints a line per vector, "NAME: N passed, M failed" and the
 * largest voltage difference over all vectors; exits 1 when any failed.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "lowg_controller.h"

#define N_COLUMNS 9
#define N_INPUTS 5
#define N_OUTPUTS 4
static const char *const COLUMNS[N_COLUMNS] = {
    "tension_measured_n", "load_accel_measured_m_s2", "reference_n", "current_measured_a",
    "drum_angle_measured_rad", "controller_voltage_v", "kp_v_per_nm", "ki_v_per_nm_s",
    "kd_v_s_per_nm"};

typedef struct {
    double max_diff[N_OUTPUTS], max_mag[N_OUTPUTS];
    long samples, unstable;  /* samples with an output not finite or out of its bounds */
} result;

/* Whether the controller's outputs are finite and within their bounds. */
static int stable(const lowg_state *s, LOWG_REAL u)
{
    const LOWG_REAL v[4] = {u, s->kp, s->ki, s->kd};
    int k;
    for (k = 0; k < 4; k++)
        if (!isfinite((double)v[k]))
            return 0;
    return -LOWG_VOLTAGE_LIMIT_V <= u && u <= LOWG_VOLTAGE_LIMIT_V
           && s->kp_min <= s->kp && s->kp <= s->kp_max && s->ki_min <= s->ki
           && s->ki <= s->ki_max && s->kd_min <= s->kd && s->kd <= s->kd_max;
}

static int header_value(const char *line, const char *key, double *out)
{
    size_t n = strlen(key);
    if (strncmp(line + 2, key, n) != 0 || line[2 + n] != ' ')
        return 0;
    *out = strtod(line + 3 + n, NULL);
    return 1;
}

/* Replays one vector; 0 when it could not be read (the reason on stderr). */
static int replay(const char *path, result *res)
{
    char line[1024];
    double mass_kg = NAN, start_v = NAN, learn_from = NAN;
    int seen_columns = 0, k;
    long sample = 0;
    lowg_state s;
    FILE *f;

    memset(res, 0, sizeof *res);
    f = fopen(path, "r");
    if (f == NULL) {
        fprintf(stderr, "%s: cannot open\n", path);
        return 0;
    }
    while (fgets(line, sizeof line, f) != NULL) {
        double v[N_COLUMNS];
        char *p = line, *end;
        if (line[0] == '#') {
            header_value(line, "mass_kg", &mass_kg);
            header_value(line, "start_voltage_v", &start_v);
            header_value(line, "learning_from_sample", &learn_from);
            continue;
        }
        if (!seen_columns) {  /* the column names: must be ours, in our order */
            size_t at = 0;
            for (k = 0; k < N_COLUMNS; k++) {
                size_t n = strlen(COLUMNS[k]);
                if (strncmp(line + at, COLUMNS[k], n) != 0) {
                    fprintf(stderr, "%s: column %d is not %s\n", path, k + 1, COLUMNS[k]);
                    fclose(f);
                    return 0;
                }
                at += n + 1;
            }
            if (isnan(mass_kg) || isnan(start_v) || isnan(learn_from)) {
                fprintf(stderr, "%s: no mass_kg, start_voltage_v or learning_from_sample\n",
                        path);
                fclose(f);
                return 0;
            }
            if (lowg_reset(&s, (LOWG_REAL)mass_kg, (LOWG_REAL)start_v) != LOWG_OK) {
                fprintf(stderr, "%s: %g kg is outside the table\n", path, mass_kg);
                fclose(f);
                return 0;
            }
            seen_columns = 1;
            continue;
        }
        for (k = 0; k < N_COLUMNS; k++) {
            v[k] = strtod(p, &end);
            if (end == p) {
                fprintf(stderr, "%s: sample %ld, column %d is not a number\n", path, sample,
                        k + 1);
                fclose(f);
                return 0;
            }
            p = end + 1;
        }
        if ((double)sample >= learn_from)
            lowg_start_learning(&s);
        {
            LOWG_REAL out[N_OUTPUTS];
            out[0] = lowg_step(&s, (LOWG_REAL)v[0], (LOWG_REAL)v[1], (LOWG_REAL)v[2],
                               (LOWG_REAL)v[3], (LOWG_REAL)v[4]);
            lowg_gains(&s, &out[1], &out[2], &out[3]);
            if (!stable(&s, out[0]))
                res->unstable++;
            for (k = 0; k < N_OUTPUTS; k++) {
                double got = (double)out[k], want = v[N_INPUTS + k];
                double diff = fabs(got - want);
                if (diff > res->max_diff[k] || isnan(diff))
                    res->max_diff[k] = isnan(diff) ? (double)INFINITY : diff;
                if (fabs(want) > res->max_mag[k])
                    res->max_mag[k] = fabs(want);
            }
        }
        sample++;
    }
    fclose(f);
    res->samples = sample;
    if (sample == 0) {
        fprintf(stderr, "%s: no samples\n", path);
        return 0;
    }
    return 1;
}

int main(int argc, char **argv)
{
    int passed = 0, failed = 0, i, k;
    double tol, worst_v = -1.0, worst_rel = 0.0;
    const char *worst = "none";

    if (argc < 4) {
        fprintf(stderr, "usage: %s NAME REL_TOL|- VECTOR.csv...\n", argv[0]);
        return 2;
    }
    tol = strcmp(argv[2], "-") == 0 ? (double)INFINITY : strtod(argv[2], NULL);
    for (i = 3; i < argc; i++) {
        result res;
        int ok = replay(argv[i], &res);
        double rel[N_OUTPUTS];
        for (k = 0; k < N_OUTPUTS; k++) {  /* relative to the output's scale in the trace */
            rel[k] = res.max_mag[k] > 0.0 ? res.max_diff[k] / res.max_mag[k]
                                          : res.max_diff[k];
            if (!(rel[k] <= tol))
                ok = 0;
        }
        if (res.unstable)
            ok = 0;
        if (res.samples > 0 && !(res.max_diff[0] <= worst_v)) {
            worst_v = res.max_diff[0];
            worst_rel = rel[0];
            worst = argv[i];
        }
        if (ok)
            passed++;
        else
            failed++;
        if (res.samples > 0)
            printf("%s: %s %s: %ld samples; voltage max |diff| %.3g V (%.3g of %.4g V); "
                   "k_p %.3g, k_i %.3g, k_d %.3g relative%s\n",
                   argv[1], ok ? "PASS" : "FAIL", argv[i], res.samples, res.max_diff[0],
                   rel[0], res.max_mag[0], rel[1], rel[2], rel[3],
                   res.unstable ? "; NOT FINITE OR OUT OF BOUNDS" : "");
        else
            printf("%s: FAIL %s: not read\n", argv[1], argv[i]);
    }
    printf("%s: %d passed, %d failed\n", argv[1], passed, failed);
    printf("%s: largest voltage difference from lowg's simulator %.3g V (%.3g of the "
           "trace's largest |u|), %s\n", argv[1], worst_v, worst_rel, worst);
    return failed ? 1 : 0;
}
