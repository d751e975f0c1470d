/* lowg_controller.h: the reference RBF-PID with feed-forward of a lowg gain table (C99),
 * with the disturbance observer's compensation in an observer table (LOWG_OBSERVER 1).
 *
 * One call of lowg_step per control period LOWG_SAMPLE_TIME_S: measured tension (N),
 * measured load acceleration (m/s^2), tension reference (N), motor current (A) and drum
 * angle (rad) in, the voltage to apply (V) out (current and angle are read by the observer
 * alone). It computes exactly what lowg's simulator computes (rig/kernel.py): the RBF
 * identifier's update and Jacobian, the gains' learning with the dead zone and the bounds,
 * the incremental PID with its derivative filter, the feed-forward of the measured
 * acceleration and its integral, the observer's estimate and compensation, and the clip at
 * LOWG_VOLTAGE_LIMIT_V with anti-windup.
 *
 * No dynamic memory, no I/O; only exp (expf in the float build) from libm. The caller owns
 * the state; nothing else is kept between calls. Not reentrant on one state, safe on
 * several. docs/controller.md describes the law line by line.
 */
#ifndef LOWG_CONTROLLER_H
#define LOWG_CONTROLLER_H

#include "gains.h"
#include "lowg_observer.h"

#if LOWG_GAINS_FORMAT != 2 && LOWG_GAINS_FORMAT != 3
#error "lowg_controller.c implements lowg-gains/2 and lowg-gains/3 tables"
#endif

#define LOWG_OK 0
#define LOWG_E_MASS_RANGE (-1) /* the load is outside the table's rows: not validated */

typedef struct {
    lowg_row row;  /* the table at this load (interpolated), continuous units */
    LOWG_REAL beta;  /* derivative filter: e_f += beta (e - e_f), T_s / (T_f + T_s) */
    /* gains now, incremental, V/(N m): k_p, k_i T_s, k_d / T_s; their bounds; k_i T_s at start */
    LOWG_REAL kp, ki, kd;
    LOWG_REAL kp_min, kp_max, ki_min, ki_max, kd_min, kd_max;
    LOWG_REAL ki0;
    /* the RBF net now and one sample before (momentum) */
    LOWG_REAL c[LOWG_RBF_HIDDEN][LOWG_RBF_INPUTS], b[LOWG_RBF_HIDDEN], w[LOWG_RBF_HIDDEN];
    LOWG_REAL c1[LOWG_RBF_HIDDEN][LOWG_RBF_INPUTS], b1[LOWG_RBF_HIDDEN], w1[LOWG_RBF_HIDDEN];
    LOWG_REAL x[LOWG_RBF_INPUTS];  /* the identifier's input: du (V), y(k-1), y(k-2) (N m) */
    LOWG_REAL u_fb;    /* the feedback part of the voltage, V */
    LOWG_REAL u_prev;  /* the voltage computed at the previous sample, V */
    LOWG_REAL y_prev;  /* the sling torque r F_m at the previous sample, N m */
    LOWG_REAL e1, ef1, ef2;  /* the error one sample ago, the filtered error one and two, N m */
    LOWG_REAL a_int;   /* integral of the measured load acceleration, m/s */
    long quiet;        /* samples in the dead zone in a row (saturates at the counter) */
#if LOWG_OBSERVER
    lowg_observer obs;  /* the disturbance observer's state (lowg_observer.h) */
#endif
    int first;         /* the next sample is the first since the reset */
    int learning;      /* the gains learn: the static stage has ended */
} lowg_state;

/* The row at mass_kg by the table's rule (linear between rows); LOWG_E_MASS_RANGE outside
 * LOWG_MASS_MIN_KG..LOWG_MASS_MAX_KG (and for NaN), LOWG_OK otherwise. */
int lowg_row_at(lowg_row *out, LOWG_REAL mass_kg);

/* The holding state the simulator starts from: the row at mass_kg, the learned gains and
 * the net at the row's start, errors and the acceleration integral at zero, the static
 * stage (no gain learning), and the integrator at voltage_v, the voltage the drive applies
 * at hand-over (R i, the holding voltage, when the drum holds the load at rest; 0 from rest
 * at zero tension). LOWG_E_MASS_RANGE (the state untouched: do not run) or LOWG_OK. */
int lowg_reset(lowg_state *s, LOWG_REAL mass_kg, LOWG_REAL voltage_v);

/* The static stage has ended (the load is set free to move): the gains learn from the
 * next lowg_step on, until the next reset. */
void lowg_start_learning(lowg_state *s);

/* One control period: the voltage to apply, V (within +-LOWG_VOLTAGE_LIMIT_V). current_a
 * and drum_angle_rad: the motor current and the drum encoder's angle (read by an observer
 * table's controller; any value otherwise). */
LOWG_REAL lowg_step(lowg_state *s, LOWG_REAL force_n, LOWG_REAL accel_m_s2,
                    LOWG_REAL reference_n, LOWG_REAL current_a, LOWG_REAL drum_angle_rad);

/* The gains now, continuous units: k_p V/(N m), k_i V/(N m s), k_d V s/(N m). */
void lowg_gains(const lowg_state *s, LOWG_REAL *kp_v_per_nm, LOWG_REAL *ki_v_per_nm_s,
                LOWG_REAL *kd_v_s_per_nm);

#endif /* LOWG_CONTROLLER_H */
