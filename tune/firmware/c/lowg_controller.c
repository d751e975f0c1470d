/* lowg_controller.c: the reference RBF-PID with feed-forward (see lowg_controller.h).
 *
 * Every expression is written in the order lowg's simulator evaluates it (rig/kernel.py,
 * _run_one and rbf_step), so the double build reproduces it to the last bits. */
#include "lowg_controller.h"

#ifdef LOWG_FLOAT
#define LOWG_EXP expf
#else
#define LOWG_EXP exp
#endif

static LOWG_REAL clamp(LOWG_REAL v, LOWG_REAL lo, LOWG_REAL hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

static LOWG_REAL magnitude(LOWG_REAL v)
{
    return v < LOWG_R(0.0) ? -v : v;
}

int lowg_row_at(lowg_row *out, LOWG_REAL mass_kg)
{
    const lowg_row *lo, *hi;
    LOWG_REAL dm, t;
    int j, n, i;

    if (!(mass_kg >= LOWG_MASS_MIN_KG && mass_kg <= LOWG_MASS_MAX_KG))
        return LOWG_E_MASS_RANGE;
    for (j = 0; j < LOWG_N_LOADS - 1 && !(mass_kg < lowg_rows[j + 1].mass_kg); j++) {
    }
    /* rows[j].mass_kg <= mass_kg < rows[j + 1].mass_kg, or j is the last row */
    if (j == LOWG_N_LOADS - 1 || mass_kg == lowg_rows[j].mass_kg) {
        *out = lowg_rows[j];
        return LOWG_OK;
    }
    lo = &lowg_rows[j];
    hi = &lowg_rows[j + 1];
    dm = hi->mass_kg - lo->mass_kg;
    t = mass_kg - lo->mass_kg;
    /* v = (v_hi - v_lo) / (m_hi - m_lo) (m - m_lo) + v_lo, as numpy.interp */
#define LOWG_LERP(f) ((hi->f - lo->f) / dm * t + lo->f)
#define LOWG_LERP_FIELD(name) out->name = LOWG_LERP(name);
    LOWG_ROW_SCALARS(LOWG_LERP_FIELD)
    for (n = 0; n < LOWG_RBF_HIDDEN; n++) {
        for (i = 0; i < LOWG_RBF_INPUTS; i++)
            out->rbf_centres[n][i] = LOWG_LERP(rbf_centres[n][i]);
        out->rbf_widths[n] = LOWG_LERP(rbf_widths[n]);
        out->rbf_weights[n] = LOWG_LERP(rbf_weights[n]);
    }
#define LOWG_LERP_MATRIX(name, rows, cols) \
    for (n = 0; n < (rows); n++) \
        for (i = 0; i < (cols); i++) \
            out->name[n][i] = LOWG_LERP(name[n][i]);
    LOWG_ROW_ARRAYS(LOWG_LERP_MATRIX)
#undef LOWG_LERP_MATRIX
#undef LOWG_LERP_FIELD
#undef LOWG_LERP
    out->mass_kg = mass_kg;
    return LOWG_OK;
}

int lowg_reset(lowg_state *s, LOWG_REAL mass_kg, LOWG_REAL voltage_v)
{
    const LOWG_REAL ts = LOWG_SAMPLE_TIME_S;
    lowg_row row;
    int n, i;

    if (lowg_row_at(&row, mass_kg) != LOWG_OK)
        return LOWG_E_MASS_RANGE;
    s->row = row;
    s->beta = ts / (row.derivative_filter_s + ts);
    s->kp = row.kp_v_per_nm;
    s->ki = row.ki_v_per_nm_s * ts;
    s->kd = row.kd_v_s_per_nm / ts;
    s->kp_min = row.kp_min_v_per_nm;
    s->kp_max = row.kp_max_v_per_nm;
    s->ki_min = row.ki_min_v_per_nm_s * ts;
    s->ki_max = row.ki_max_v_per_nm_s * ts;
    s->kd_min = row.kd_min_v_s_per_nm / ts;
    s->kd_max = row.kd_max_v_s_per_nm / ts;
    s->ki0 = s->ki;
    for (n = 0; n < LOWG_RBF_HIDDEN; n++) {
        for (i = 0; i < LOWG_RBF_INPUTS; i++)
            s->c[n][i] = s->c1[n][i] = row.rbf_centres[n][i];
        s->b[n] = s->b1[n] = row.rbf_widths[n];
        s->w[n] = s->w1[n] = row.rbf_weights[n];
    }
    for (i = 0; i < LOWG_RBF_INPUTS; i++)
        s->x[i] = LOWG_R(0.0);
    s->u_fb = s->u_prev = voltage_v;
    s->y_prev = s->e1 = s->ef1 = s->ef2 = s->a_int = LOWG_R(0.0);
    s->quiet = 0;
    s->first = 1;
    s->learning = 0;
#if LOWG_OBSERVER
    lowg_observer_reset(&s->obs, voltage_v);
#endif
    return LOWG_OK;
}

void lowg_start_learning(lowg_state *s)
{
    s->learning = 1;
}

/* One online step of the RBF identifier on the input s->x and the new target y (N m):
 * gradient descent with momentum on (y - y_m)^2 / 2; returns the Jacobian estimate dy/du
 * with the updated net and this step's activations. */
static LOWG_REAL rbf_step(lowg_state *s, LOWG_REAL y)
{
    const LOWG_REAL lr = LOWG_RBF_LEARNING_RATE, mom = LOWG_RBF_MOMENTUM;
    LOWG_REAL h[LOWG_RBF_HIDDEN], d2[LOWG_RBF_HIDDEN];
    LOWG_REAL ym = LOWG_R(0.0), err, jac = LOWG_R(0.0);
    int j, i;

    for (j = 0; j < LOWG_RBF_HIDDEN; j++) {  /* h_j = exp(-|x - c_j|^2 / (2 b_j^2)) */
        d2[j] = LOWG_R(0.0);
        for (i = 0; i < LOWG_RBF_INPUTS; i++) {
            const LOWG_REAL d = s->x[i] - s->c[j][i];
            d2[j] += d * d;
        }
        h[j] = LOWG_EXP(-d2[j] / (LOWG_R(2.0) * s->b[j] * s->b[j]));
        ym += s->w[j] * h[j];
    }
    err = y - ym;
    for (j = 0; j < LOWG_RBF_HIDDEN; j++) {
        const LOWG_REAL bj = s->b[j], wj = s->w[j];
        const LOWG_REAL g = err * wj * h[j];
        const LOWG_REAL wn = wj + lr * err * h[j] + mom * (wj - s->w1[j]);
        const LOWG_REAL bn = bj + lr * g * d2[j] / (bj * bj * bj) + mom * (bj - s->b1[j]);
        for (i = 0; i < LOWG_RBF_INPUTS; i++) {
            const LOWG_REAL cji = s->c[j][i];
            const LOWG_REAL cn = cji + lr * g * (s->x[i] - cji) / (bj * bj)
                                 + mom * (cji - s->c1[j][i]);
            s->c1[j][i] = cji;
            s->c[j][i] = cn;
        }
        s->w1[j] = wj;
        s->b1[j] = bj;
        s->w[j] = wn;
        s->b[j] = bn > LOWG_RBF_MIN_WIDTH ? bn : LOWG_RBF_MIN_WIDTH;
    }
    for (j = 0; j < LOWG_RBF_HIDDEN; j++)  /* dy_m/du = sum w_j h_j (c_j1 - x_1) / b_j^2 */
        jac += s->w[j] * h[j] * (s->c[j][0] - s->x[0]) / (s->b[j] * s->b[j]);
    return jac;
}

LOWG_REAL lowg_step(lowg_state *s, LOWG_REAL force_n, LOWG_REAL accel_m_s2,
                    LOWG_REAL reference_n, LOWG_REAL current_a, LOWG_REAL drum_angle_rad)
{
    const LOWG_REAL r = LOWG_DRUM_RADIUS_M, lim = LOWG_VOLTAGE_LIMIT_V;
    const lowg_row *row = &s->row;
    /* the error and its increments: x_c1 = e(k) - e(k-1), x_c2 = e(k), x_c3 = d2 e_f(k) */
    const LOWG_REAL e = r * (reference_n - force_n);
    const LOWG_REAL ef = s->ef1 + s->beta * (e - s->ef1);
    const LOWG_REAL xc1 = e - s->e1, xc2 = e, xc3 = ef - LOWG_R(2.0) * s->ef1 + s->ef2;
    const LOWG_REAL y = r * force_n;
    LOWG_REAL jac, uff, u, du_obs = LOWG_R(0.0);
#if LOWG_OBSERVER
    const LOWG_REAL tau_known = -r * reference_n;  /* the known drum torque, N m */
#else
    (void)current_a;
    (void)drum_angle_rad;
#endif

    if (s->first) {  /* the first input: no increment, the torque now for both past ones */
        s->x[0] = LOWG_R(0.0);
        s->x[1] = y;
        s->x[2] = y;
    }
    jac = rbf_step(s, y);
    if (s->learning) {  /* dk = eta e J x_c, each gain kept in its bounds */
        s->kp = clamp(s->kp + row->eta_p * e * jac * xc1, s->kp_min, s->kp_max);
        s->kd = clamp(s->kd + row->eta_d * e * jac * xc3, s->kd_min, s->kd_max);
        if (row->dead_zone_n > LOWG_R(0.0) && magnitude(e) <= row->dead_zone_n * r) {
            if (s->quiet < LOWG_DEAD_ZONE_SAMPLES)
                s->quiet++;
            if (LOWG_DEAD_ZONE_RULE == LOWG_DEAD_ZONE_LITERAL
                || s->quiet >= LOWG_DEAD_ZONE_SAMPLES)
                s->ki = s->ki0;
        } else {
            s->ki = clamp(s->ki + row->eta_i * e * jac * xc2, s->ki_min, s->ki_max);
            s->quiet = 0;
        }
    }
    /* incremental PID, feed-forward of a and its integral, the clip with anti-windup */
    s->u_fb += s->kp * xc1 + s->ki * xc2 + s->kd * xc3;
    s->a_int += accel_m_s2 * LOWG_SAMPLE_TIME_S;
    uff = row->ff_accel_v_s2_per_m * accel_m_s2 + row->ff_velocity_v_s_per_m * s->a_int;
#if LOWG_OBSERVER
    du_obs = lowg_observer_correct(&s->obs, row, s->first, force_n, accel_m_s2, reference_n,
                                   current_a, drum_angle_rad, tau_known);
#endif
    u = clamp(s->u_fb + uff + du_obs, -lim, lim);
    s->u_fb = u - uff - du_obs;
    /* the identifier's next input: [du(k), y(k), y(k-1)] */
    s->x[0] = u - s->u_prev;
    s->x[1] = y;
    s->x[2] = s->first ? y : s->y_prev;
    s->u_prev = u;
    s->y_prev = y;
    s->e1 = e;
    s->ef2 = s->ef1;
    s->ef1 = ef;
#if LOWG_OBSERVER
    lowg_observer_predict(&s->obs, row, u, accel_m_s2, tau_known);
#endif
    s->first = 0;
    return u;
}

void lowg_gains(const lowg_state *s, LOWG_REAL *kp_v_per_nm, LOWG_REAL *ki_v_per_nm_s,
                LOWG_REAL *kd_v_s_per_nm)
{
    *kp_v_per_nm = s->kp;
    *ki_v_per_nm_s = s->ki / LOWG_SAMPLE_TIME_S;
    *kd_v_s_per_nm = s->kd * LOWG_SAMPLE_TIME_S;
}
