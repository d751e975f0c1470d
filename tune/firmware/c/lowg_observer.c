/* lowg_observer.c: the disturbance observer (see lowg_observer.h), in the order of
 * rig/observer.py's kernel functions, so the double build reproduces them to the last bit. */
#include "lowg_observer.h"

#if LOWG_OBSERVER
/* sum_i row[i] x[i], summed in order from 0 (as the simulator's _dot) */
static LOWG_REAL dot7(const LOWG_REAL row[LOWG_OBS_STATES], const LOWG_REAL x[LOWG_OBS_STATES])
{
    LOWG_REAL acc = LOWG_R(0.0);
    int i;
    for (i = 0; i < LOWG_OBS_STATES; i++)
        acc += row[i] * x[i];
    return acc;
}

void lowg_observer_reset(lowg_observer *o, LOWG_REAL voltage_v)
{
    int i;
    for (i = 0; i < LOWG_OBS_STATES; i++)
        o->z[i] = o->zc[i] = LOWG_R(0.0);
    for (i = 0; i < LOWG_OBS_HISTORY; i++)
        o->u_hist[i] = voltage_v;
    o->u_start = voltage_v;
    o->theta0 = o->tau_c_prev = LOWG_R(0.0);
    o->k = 0;
}

LOWG_REAL lowg_observer_correct(lowg_observer *o, const lowg_row *row, int first,
                                LOWG_REAL force_n, LOWG_REAL accel_m_s2,
                                LOWG_REAL reference_n, LOWG_REAL current_a,
                                LOWG_REAL drum_angle_rad, LOWG_REAL tau_known)
{
    LOWG_REAL meas[LOWG_OBS_MEASURED], innov[LOWG_OBS_MEASURED], tau_c, du;
    int q;

    if (first) {  /* at rest where the first sample says */
        o->theta0 = drum_angle_rad;
        for (q = 0; q < LOWG_OBS_STATES; q++)
            o->z[q] = row->obs_z0[q][0] * (force_n - reference_n) + row->obs_z0[q][1] * current_a
                      + row->obs_z0[q][2] * reference_n;
    }
    meas[0] = force_n - reference_n;
    meas[1] = current_a;
    meas[2] = drum_angle_rad - o->theta0;
    for (q = 0; q < LOWG_OBS_MEASURED; q++)
        innov[q] = meas[q] - dot7(row->obs_c[q], o->z) - row->obs_dk[q][0] * accel_m_s2
                   - row->obs_dk[q][1] * tau_known;
    for (q = 0; q < LOWG_OBS_STATES; q++)
        o->zc[q] = o->z[q] + (row->obs_k[q][0] * innov[0] + row->obs_k[q][1] * innov[1]
                              + row->obs_k[q][2] * innov[2]);
    tau_c = -row->obs_gain * o->zc[LOWG_OBS_STATES - 1];
    du = row->obs_volt_per_nm * (tau_c + row->obs_current_lead * (tau_c - o->tau_c_prev));
    o->tau_c_prev = tau_c;
    return du;
}

void lowg_observer_predict(lowg_observer *o, const lowg_row *row, LOWG_REAL u,
                           LOWG_REAL accel_m_s2, LOWG_REAL tau_known)
{
    const long n = LOWG_OBSERVER_DELAY_PERIODS, k = o->k;
    LOWG_REAL u_old, u_now;
    int q;

    o->u_hist[k % LOWG_OBS_HISTORY] = u;
    u_old = k > n ? o->u_hist[(k - n - 1) % LOWG_OBS_HISTORY] : o->u_start;
    u_now = k >= n ? o->u_hist[(k - n) % LOWG_OBS_HISTORY] : o->u_start;
    for (q = 0; q < LOWG_OBS_STATES; q++)
        o->z[q] = dot7(row->obs_a[q], o->zc) + row->obs_bv[q][0] * u_old
                  + row->obs_bv[q][1] * u_now + row->obs_bk[q][0] * accel_m_s2
                  + row->obs_bk[q][1] * tau_known;
    o->k = k + 1;
}
#else
typedef int lowg_observer_off;  /* ISO C: a translation unit is not empty */
#endif
