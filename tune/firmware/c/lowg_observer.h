/* lowg_observer.h: the disturbance observer's part of the reference controller, in an
 * observer table (gains.h: LOWG_OBSERVER 1; lowg_controller.c calls it, nothing else).
 *
 * A steady-state Kalman filter on the identified model estimates a lumped drum torque d
 * from the measured tension, current and drum angle; its compensation
 * dU = R/K_T (tau_c + c_L (tau_c - tau_c(k-1))), tau_c = -k_dob d, is added to the voltage
 * outside the PID's integrator. It computes exactly what lowg's simulator computes
 * (rig/observer.py: start, correct, compensate, predict), in the same order. */
#ifndef LOWG_OBSERVER_H
#define LOWG_OBSERVER_H

#include "gains.h"

#ifndef LOWG_OBSERVER
#define LOWG_OBSERVER 0  /* a lowg-gains/2 table: the paper's law alone */
#endif
#define LOWG_OBS_STATES 7    /* drum (5), the force sensor's lag, the disturbance d */
#define LOWG_OBS_MEASURED 3  /* tension minus reference, current, drum angle */
#define LOWG_OBS_HISTORY 12  /* computed voltages kept for the delay (as the simulator) */

#if LOWG_OBSERVER
typedef struct {
    LOWG_REAL z[LOWG_OBS_STATES];  /* the prior estimate of this sample's state */
    LOWG_REAL zc[LOWG_OBS_STATES]; /* the current estimate, this sample's measurements in */
    LOWG_REAL u_hist[LOWG_OBS_HISTORY];  /* computed voltages by sample, [k % HISTORY] */
    LOWG_REAL u_start;  /* the voltage at reset: the one before the first computed */
    LOWG_REAL theta0;   /* the drum angle at the first sample, rad */
    LOWG_REAL tau_c_prev;  /* the compensated torque one sample ago, N m */
    long k;             /* samples since the reset */
} lowg_observer;

/* At reset: no estimate yet, every past voltage voltage_v. */
void lowg_observer_reset(lowg_observer *o, LOWG_REAL voltage_v);

/* This sample's current estimate from its measurements (first: the first sample since the
 * reset, where the observer starts at rest as it says), and its compensation's voltage, V.
 * tau_known: the known drum torque -r F_ref, N m. */
LOWG_REAL lowg_observer_correct(lowg_observer *o, const lowg_row *row, int first,
                                LOWG_REAL force_n, LOWG_REAL accel_m_s2,
                                LOWG_REAL reference_n, LOWG_REAL current_a,
                                LOWG_REAL drum_angle_rad, LOWG_REAL tau_known);

/* The prior of the next sample, with this period's voltages (u the one just computed). */
void lowg_observer_predict(lowg_observer *o, const lowg_row *row, LOWG_REAL u,
                           LOWG_REAL accel_m_s2, LOWG_REAL tau_known);
#endif

#endif /* LOWG_OBSERVER_H */
