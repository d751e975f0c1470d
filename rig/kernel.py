"""The compiled closed-loop kernel: one loop over time per candidate, candidates in parallel.

Everything is precomputed by :mod:`rig.simulator`: the exact zero-order-hold plant
matrices for sliding and for stuck drum (``ad``, ``bd``; the drum's five states and the two
sensor lags of :func:`rig.linear.loop_state_space`), the tension output rows (``cc``,
``dd``), the noise draws and the scenario inputs. Per controller period T_s the controller
samples the force sensor, computes a voltage, and the plant takes ``n_sub`` exact steps,
each deciding stick or slip (Karnopp's rule). The voltage computed at t_k reaches the drive
``delay`` later (:class:`rig.loop.LoopParams`), clipped at the drive's limit; until then the
drive holds the one before. A delay that ends inside a plant step splits that step in two
exact steps (``adf``, ``bdf``).

- stuck: the drum stays while |K_T i - r F + tau_ripple| <= static friction of that sign;
- sliding: Coulomb (+ Stribeck) friction of the sliding direction is held over the step,
  viscous friction is in the matrices; if the speed crosses zero within a step, the
  drum stops there and the stick test decides whether it stays.

The tension has direct feedthrough of the held inputs (load acceleration, drum torque),
so it jumps where they step, at the sample instants; a sample takes the mean of the two
sides, which is the continuous signal's value there for inputs sampled mid-period.
"""

import math
import threading

import numba
import numpy as np

from . import observer

# Held around every call of a parallel kernel: the threads of one process (a fleet's rigs)
# launch them one at a time. Each launch already spreads over the cores, and numba's
# workqueue threading layer (where neither OpenMP nor TBB is installed) aborts on
# concurrent launches. The kernels release the GIL meanwhile (nogil).
LAUNCH = threading.Lock()

# Plant scalars, pp[j, :]: the drum and its friction, then the loop (delay in whole periods
# and the plant step it ends on, sensor lags on or off, the drive's voltage limit).
(P_R, P_LA, P_TP, P_KT, P_B, P_FCP, P_FCN, P_SP, P_SN, P_WS, P_RIPTS, P_DELAY_N, P_DELAY_S,
 P_DELAY_SPLIT, P_FLAG, P_ALAG, P_UMAX, P_ENC) = range(18)
N_PLANT = 18  # P_ENC: the drum encoder's step the controller reads, rad (0: exact)
NX = 7  # plant states: rig.linear.STATE, then the force sensor and the accelerometer
NU_HIST = 12  # computed voltages kept for the delay (up to 10 periods, see rig.loop)
# Controller scalars, cp[j, :]
(C_KIND, C_KP, C_KI, C_KD, C_BETA, C_FFA, C_FFV, C_LR, C_MOM, C_ETAP, C_ETAI,
 C_ETAD, C_DZ, C_DZRULE, C_DZN, C_KPMIN, C_KPMAX, C_KIMIN, C_KIMAX, C_KDMIN, C_KDMAX,
 C_BMIN, C_R, C_UMAX, C_OBS, C_ODN, C_KDOB, C_CLEAD, C_VPT) = range(29)
N_CTRL = 29  # C_R, C_UMAX: the controller's drum radius and voltage limit (its own, or the plant's)
# C_OBS..C_VPT: a disturbance observer (rig.observer) on (1) or off, the whole periods of
# delay its model has, the compensation's gain, current lead and R/K_T.
NO, NM = observer.N_OBSERVER, observer.N_MEASURED  # its states and measurements
KIND_OPEN, KIND_PID, KIND_RBF, KIND_REPLAY = 0, 1, 2, 3

SIGNALS = (
    "tension_n", "tension_measured_n", "reference_n", "rod_angle_rad", "drum_angle_rad",
    "drum_velocity_rad_s", "current_a", "voltage_v", "controller_voltage_v", "feedforward_v",
    "kp_v_per_nm",
    "ki_v_per_nm_s", "kd_v_s_per_nm", "load_position_m", "load_velocity_m_s",
    "load_accel_m_s2", "load_accel_measured_m_s2", "rbf_output_nm", "jacobian_nm_per_v",
    "drum_stuck", "ripple_nm", "friction_nm", "disturbance_estimate_nm", "current_measured_a",
    "drum_angle_measured_rad",
)
(S_F, S_FM, S_REF, S_ROD, S_DRUM, S_W, S_I, S_U, S_UC, S_UFF, S_KP, S_KI, S_KD, S_Y, S_V,
 S_A, S_AM, S_YM, S_JAC, S_STUCK, S_RIP, S_FRIC, S_DHAT, S_IM,
 S_THM) = range(len(SIGNALS))


@numba.njit(cache=True)
def rbf_step(x, y, c, b, w, c1, b1, w1, lr, mom, min_width, h):
    """One online step of the RBF identifier; returns (y_m, dy/du estimate).

    x: input (3,), y: target, N m; c, b, w: parameters now (updated in place);
    c1, b1, w1: their previous values (for momentum, updated in place); h: scratch (2 x
    hidden: the activations, then the squared distances).
    Gradient descent on (y - y_m)^2 / 2 with momentum, as in section 4.2.1.
    """
    nh, ni = c.shape
    ym = 0.0
    for j in range(nh):
        d2 = 0.0
        for i in range(ni):
            d = x[i] - c[j, i]
            d2 += d * d
        h[nh + j] = d2
        h[j] = math.exp(-d2 / (2.0 * b[j] * b[j]))
        ym += w[j] * h[j]
    err = y - ym
    for j in range(nh):
        d2 = h[nh + j]
        bj, wj = b[j], w[j]
        g = err * wj * h[j]
        wn = wj + lr * err * h[j] + mom * (wj - w1[j])
        bn = bj + lr * g * d2 / (bj * bj * bj) + mom * (bj - b1[j])
        for i in range(ni):
            cn = c[j, i] + lr * g * (x[i] - c[j, i]) / (bj * bj) + mom * (c[j, i] - c1[j, i])
            c1[j, i] = c[j, i]
            c[j, i] = cn
        w1[j], b1[j] = wj, bj
        w[j] = wn
        b[j] = bn if bn > min_width else min_width
    jac = 0.0
    for j in range(nh):
        jac += w[j] * h[j] * (c[j, 0] - x[0]) / (b[j] * b[j])
    return ym, jac


@numba.njit(cache=True, inline="always")
def _dot5(row, x):
    return row[0] * x[0] + row[1] * x[1] + row[2] * x[2] + row[3] * x[3] + row[4] * x[4]


@numba.njit(cache=True, inline="always")
def _advance(ad, bd, src, dst, volt, a, tau):
    """One exact step: dst <- Ad src + Bd [U, a, tau] (src read once: dst may be written
    while the rows are summed)."""
    s0, s1, s2, s3, s4, s5, s6 = src[0], src[1], src[2], src[3], src[4], src[5], src[6]
    for q in range(NX):
        row = ad[q]
        dst[q] = (row[0] * s0 + row[1] * s1 + row[2] * s2 + row[3] * s3 + row[4] * s4
                  + row[5] * s5 + row[6] * s6 + bd[q, 0] * volt + bd[q, 1] * a
                  + bd[q, 2] * tau)


@numba.njit(cache=True, inline="always")
def _ripple_index(step, h, rip_ts):
    """The ripple sample a plant step starts in (its time step * h over rip_ts)."""
    return int(step * h / rip_ts + 1e-9)


@numba.njit(cache=True)
def _next_ripple_step(i_rip, step, h, rip_ts):
    """The first plant step after ``step`` that starts in a ripple sample after i_rip: from
    an estimate a little early, stepped on by the exact rule (the index never decreases)."""
    nxt = max(step + 1, math.ceil((i_rip + 1) * rip_ts / h) - 2)
    while _ripple_index(nxt, h, rip_ts) <= i_rip:
        nxt += 1
    return nxt


@numba.njit(cache=True, inline="always")
def _put(out, slot, j, s, k, value):
    if slot[s] >= 0:
        out[j, slot[s], k] = value


@numba.njit(cache=True, inline="always")
def _clamp(v, lo, hi):
    return lo if v < lo else (hi if v > hi else v)


@numba.njit(cache=True)
def _run_one(j, ad, bd, adf, bdf, cc, dd, pp, harm, cp, net_c, net_b, net_w, obs, x0, stuck0,
             u0, accel, jerk, fref, uplay, ripple, fnoise, anoise, inoise, ts, n_sub, k_static,
             braked, div_n, slot, out, diverged):
    n = fref.shape[1]
    h = ts / n_sub
    r, la, tp, kt, visc = pp[j, P_R], pp[j, P_LA], pp[j, P_TP], pp[j, P_KT], pp[j, P_B]
    fcp, fcn, sp, sn, ws = pp[j, P_FCP], pp[j, P_FCN], pp[j, P_SP], pp[j, P_SN], pp[j, P_WS]
    rip_ts = pp[j, P_RIPTS]
    delay_n, delay_s = int(pp[j, P_DELAY_N]), int(pp[j, P_DELAY_S])
    split = pp[j, P_DELAY_SPLIT]  # the delay ends inside plant step delay_s, this far into it
    force_lag, accel_lag, umax = pp[j, P_FLAG] > 0.0, pp[j, P_ALAG] > 0.0, pp[j, P_UMAX]
    n_rip = ripple.shape[1]
    has_friction = fcp > 0.0 or fcn > 0.0 or sp > 0.0 or sn > 0.0
    has_stribeck = sp != 0.0 or sn != 0.0
    has_fn, has_an, has_in = fnoise.shape[1] > 0, anoise.shape[1] > 0, inoise.shape[1] > 0
    enc = pp[j, P_ENC]

    adj, bdj, ccj, ddj, ripj = ad[j], bd[j], cc[j], dd[j], ripple[j]
    x = x0[j].copy()
    xn = np.empty(NX)
    stuck = (stuck0[j] and has_friction) or braked
    direction = 0.0
    kind = int(cp[j, C_KIND])
    kp, ki, kd = cp[j, C_KP], cp[j, C_KI], cp[j, C_KD]
    ki0 = ki
    beta, ffa, ffv = cp[j, C_BETA], cp[j, C_FFA], cp[j, C_FFV]
    lr, mom, bmin = cp[j, C_LR], cp[j, C_MOM], cp[j, C_BMIN]
    rc, uc_max = cp[j, C_R], cp[j, C_UMAX]
    eta_p, eta_i, eta_d = cp[j, C_ETAP], cp[j, C_ETAI], cp[j, C_ETAD]
    dz, dz_rule, dz_n = cp[j, C_DZ], int(cp[j, C_DZRULE]), int(cp[j, C_DZN])
    kp_min, ki_min, kd_min = cp[j, C_KPMIN], cp[j, C_KIMIN], cp[j, C_KDMIN]
    kp_max, ki_max, kd_max = cp[j, C_KPMAX], cp[j, C_KIMAX], cp[j, C_KDMAX]
    # A row that learns no gain: its identifier changes nothing it applies (every gain
    # step is 0 e J x = 0), so it runs only where its output or Jacobian is recorded.
    identifies = kind == KIND_RBF and (eta_p != 0.0 or eta_i != 0.0 or eta_d != 0.0
                                       or slot[S_YM] >= 0 or slot[S_JAC] >= 0)
    c, b, w = net_c[j].copy(), net_b[j].copy(), net_w[j].copy()
    c1, b1, w1 = c.copy(), b.copy(), w.copy()
    hbuf = np.empty(2 * c.shape[0])
    xin = np.zeros(3)
    u_fb = u0[j]
    u_prev = u_fb  # the voltage computed at the previous sample
    u_hist = np.full(NU_HIST, u_fb)  # computed voltages by sample, u_hist[k % NU_HIST]
    volt = u_fb  # the voltage the drive applies now
    e1 = ef1 = ef2 = 0.0
    a_int = 0.0
    y_prev = 0.0
    force_left = 0.0
    quiet = 0
    ym = jac = 0.0
    # The observer: obs[j] packs A | b_voltage | b_known | K | Z0 (rows 0..NO-1) and C | D
    # (rows NO..NO+NM-1), see rig.observer.ObserverMatrices.kernel_rows; z its prior
    # estimate, uc_hist the voltages it was fed, th0 the drum angle it counts from.
    has_obs = cp[j, C_OBS] > 0.0
    obs_n = int(cp[j, C_ODN])
    kdob, clead, vpt = cp[j, C_KDOB], cp[j, C_CLEAD], cp[j, C_VPT]
    z = np.zeros(NO)
    zc = np.zeros(NO)
    innov = np.zeros(NM)
    meas = np.zeros(NM)
    uc_hist = np.full(NU_HIST, u_fb)
    tau_c_prev = tau_known = du_obs = th0 = 0.0
    i_rip = rip_next = 0

    for k in range(n):
        a_start = accel[j, k] - 0.5 * ts * jerk[j, k]  # at t_k (the sample), m/s^2
        for s in range(n_sub):
            step = k * n_sub + s
            if step >= rip_next:  # a new ripple sample (a division per sample, not per step)
                i_rip = _ripple_index(step, h, rip_ts)
                rip_next = _next_ripple_step(i_rip, step, h, rip_ts)
            a = a_start + (s + 0.5) * h * jerk[j, k]  # held over the plant step
            if s == delay_s and split == 0.0:  # the voltage of delay_n periods ago arrives
                volt = u_hist[(k - delay_n) % NU_HIST] if k >= delay_n else u0[j]
            tau_r = ripj[i_rip if i_rip < n_rip else n_rip - 1]
            for q in range(harm.shape[1]):
                tau_r += harm[j, q, 1] * math.sin(harm[j, q, 0] * x[2] + harm[j, q, 2])
            # Stick or slip for this step.
            if stuck and not braked:
                net = kt * x[0] - r * (tp + _dot5(ccj[1], x) + ddj[1, 1] * a) + tau_r
                if abs(net) > ((fcp + sp) if net > 0.0 else (fcn + sn)):
                    stuck = False
                    direction = 1.0 if net > 0.0 else -1.0
            mode = 1 if stuck else 0
            tau = 0.0
            f_sliding = 0.0
            if not stuck:
                if x[1] != 0.0:
                    direction = 1.0 if x[1] > 0.0 else -1.0
                if has_friction:
                    g = math.exp(-(x[1] / ws) ** 2) if has_stribeck else 0.0
                    f_sliding = direction * ((fcp + sp * g) if direction > 0 else (fcn + sn * g))
                tau = -r * tp + tau_r - f_sliding

            if s == 0:  # sample, control, record at t_k
                force = tp + _dot5(ccj[mode], x) + ddj[mode, 1] * a + ddj[mode, 2] * tau
                if k > 0:  # inputs step at t_k: the sample sees the mean of both sides
                    force = 0.5 * (force + force_left)
                force_m = (tp + x[5] if force_lag else force) + (fnoise[j, k] if has_fn else 0.0)
                accel_m = (x[6] if accel_lag else a_start) + (anoise[j, k] if has_an else 0.0)
                f_ref = fref[j, k]
                i_m = x[0] + (inoise[j, k] if has_in else 0.0)
                th_m = x[2] if enc == 0.0 else enc * math.floor(x[2] / enc + 0.5)
                if not math.isfinite(force) or (k >= k_static and abs(f_ref - force) > div_n):
                    diverged[j] = k
                    for q in range(out.shape[1]):
                        for kk in range(k, n):
                            out[j, q, kk] = np.nan
                    return
                uff = 0.0
                if kind == KIND_REPLAY:
                    u_prev = uplay[j, k]
                elif kind != KIND_OPEN:
                    e = rc * (f_ref - force_m)
                    ef = ef1 + beta * (e - ef1)
                    xc1, xc2, xc3 = e - e1, e, ef - 2.0 * ef1 + ef2
                    y = rc * force_m
                    if kind == KIND_RBF:
                        if k == 0:
                            xin[0], xin[1], xin[2] = 0.0, y, y
                        if identifies:
                            ym, jac = rbf_step(xin, y, c, b, w, c1, b1, w1, lr, mom, bmin,
                                               hbuf)
                        if k >= k_static:
                            kp = _clamp(kp + eta_p * e * jac * xc1, kp_min, kp_max)
                            kd = _clamp(kd + eta_d * e * jac * xc3, kd_min, kd_max)
                            if dz > 0.0 and abs(e) <= dz * rc:
                                quiet += 1
                                if dz_rule == 0 or quiet >= dz_n:
                                    ki = ki0  # literal: k_i0 inside the zone; counter: after dz_n
                            else:
                                ki = _clamp(ki + eta_i * e * jac * xc2, ki_min, ki_max)
                                quiet = 0
                    u_fb += kp * xc1 + ki * xc2 + kd * xc3
                    a_int += accel_m * ts
                    uff = ffa * accel_m + ffv * a_int
                    if has_obs:
                        tau_known = -rc * f_ref
                        if k == 0:
                            th0 = th_m
                            observer.start(obs[j], z, force_m - f_ref, i_m, f_ref)
                        meas[0], meas[1], meas[2] = force_m - f_ref, i_m, th_m - th0
                        observer.correct(obs[j], z, zc, innov, meas, accel_m, tau_known)
                        du_obs, tau_c_prev = observer.compensate(kdob, clead, vpt, zc[NO - 1],
                                                                 tau_c_prev)
                    u_new = _clamp(u_fb + uff + du_obs, -uc_max, uc_max)
                    u_fb = u_new - uff - du_obs  # anti-windup: the integrator holds the applied
                    if kind == KIND_RBF:
                        xin[0], xin[1], xin[2] = u_new - u_prev, y, y if k == 0 else y_prev
                    u_prev = u_new
                    y_prev = y
                    e1, ef2, ef1 = e, ef1, ef
                    if has_obs:  # the prior of the next sample, with this period's voltages
                        uc_hist[k % NU_HIST] = u_new
                        u_old = uc_hist[(k - obs_n - 1) % NU_HIST] if k > obs_n else u0[j]
                        u_now = uc_hist[(k - obs_n) % NU_HIST] if k >= obs_n else u0[j]
                        observer.predict(obs[j], z, zc, u_old, u_now, accel_m, tau_known)
                # The drive clips at its own limit what the controller computed (clipped at
                # the controller's limit; a held open-loop voltage is applied as it is).
                u_hist[k % NU_HIST] = u_prev if kind == KIND_OPEN else _clamp(u_prev, -umax,
                                                                              umax)
                if delay_n == 0 and delay_s == 0 and split == 0.0:
                    volt = u_hist[k % NU_HIST]
                if stuck:
                    friction = -(kt * x[0] - r * force + tau_r)
                else:
                    friction = -f_sliding - visc * x[1]
                _put(out, slot, j, S_F, k, force)
                _put(out, slot, j, S_FM, k, force_m)
                _put(out, slot, j, S_REF, k, f_ref)
                _put(out, slot, j, S_ROD, k, (r * x[2] - x[3]) / la)
                _put(out, slot, j, S_DRUM, k, x[2])
                _put(out, slot, j, S_W, k, x[1])
                _put(out, slot, j, S_I, k, x[0])
                _put(out, slot, j, S_U, k, volt)
                _put(out, slot, j, S_UC, k, u_prev)
                _put(out, slot, j, S_UFF, k, uff)
                _put(out, slot, j, S_KP, k, kp)
                _put(out, slot, j, S_KI, k, ki / ts)
                _put(out, slot, j, S_KD, k, kd * ts)
                _put(out, slot, j, S_Y, k, x[3])
                _put(out, slot, j, S_V, k, x[4])
                _put(out, slot, j, S_A, k, a_start)
                _put(out, slot, j, S_AM, k, accel_m)
                _put(out, slot, j, S_YM, k, ym)
                _put(out, slot, j, S_JAC, k, jac)
                _put(out, slot, j, S_STUCK, k, 1.0 if stuck else 0.0)
                _put(out, slot, j, S_RIP, k, tau_r)
                _put(out, slot, j, S_FRIC, k, friction)
                _put(out, slot, j, S_DHAT, k, zc[NO - 1])
                _put(out, slot, j, S_IM, k, i_m)
                _put(out, slot, j, S_THM, k, th_m)

            if s == delay_s and split > 0.0:
                # The delayed voltage arrives inside this step: two exact steps, the first
                # with the voltage held so far, the second with the one arriving.
                _advance(adf[j, 0, mode], bdf[j, 0, mode], x, xn, volt, a, tau)
                volt = u_hist[(k - delay_n) % NU_HIST] if k >= delay_n else u0[j]
                _advance(adf[j, 1, mode], bdf[j, 1, mode], xn, x, volt, a, tau)
                xn[:] = x
            else:
                _advance(adj[mode], bdj[mode], x, xn, volt, a, tau)
            if not stuck and has_friction and xn[1] * direction < 0.0:
                xn[1] = 0.0  # the drum stopped within the step
                net = kt * xn[0] - r * (tp + _dot5(ccj[1], xn) + ddj[1, 1] * a) + tau_r
                if abs(net) <= ((fcp + sp) if net > 0.0 else (fcn + sn)):
                    stuck = True
                else:
                    direction = 1.0 if net > 0.0 else -1.0
            if s == n_sub - 1:  # the tension just before t_{k+1}, with this step's inputs
                force_left = (tp + _dot5(ccj[mode], xn) + ddj[mode, 1] * a
                              + ddj[mode, 2] * tau)
            x, xn = xn, x


@numba.njit(cache=True, parallel=True, nogil=True)
def run_batch(ad, bd, adf, bdf, cc, dd, pp, harm, cp, net_c, net_b, net_w, obs, x0, stuck0,
              u0, accel, jerk, fref, uplay, ripple, fnoise, anoise, inoise, ts, n_sub,
              k_static, braked, div_n, slot, out, diverged):
    """Simulate every candidate j; traces into out[j, slot[s], k], divergence step into diverged.
    adf, bdf: the two parts of the plant step a delay ends in (where it does not end on a
    plant step). obs: each candidate's observer, (N, NO + NM, NO + 10) (zeros where it has
    none); inoise: the current sensor's noise (N, 0) without sensors."""
    for j in numba.prange(pp.shape[0]):
        # j as int64: the parallel loop's own index is unsigned, and a second signature of
        # _run_one would be compiled for it (15 s of a first run's 52)
        _run_one(np.int64(j), ad, bd, adf, bdf, cc, dd, pp, harm, cp, net_c, net_b, net_w,
                 obs, x0, stuck0, u0, accel, jerk, fref, uplay, ripple, fnoise, anoise, inoise,
                 ts, n_sub, k_static, braked, div_n, slot, out, diverged)


@numba.njit(cache=True, parallel=True, nogil=True)
def rbf_identification_error(c0, b0, w0, du, y, lr, mom, bmin, err):
    """Each start net run online, as in the RBF-PID, over one trajectory: err[j] = mean
    |y(k) - y_m(k)| of net j, N m. du[k] = U(k) - U(k-1) (V), y the sling torque (N m); the
    input predicting y(k) is [du(k-1), y(k-1), y(k-2)]."""
    n = y.shape[0]
    for j in numba.prange(c0.shape[0]):
        c, b, w = c0[j].copy(), b0[j].copy(), w0[j].copy()
        c1, b1, w1 = c.copy(), b.copy(), w.copy()
        h = np.empty(2 * c.shape[0])
        x = np.empty(3)
        x[0], x[1], x[2] = 0.0, y[0], y[0]
        total = 0.0
        for k in range(1, n):
            ym, _ = rbf_step(x, y[k], c, b, w, c1, b1, w1, lr, mom, bmin, h)
            total += abs(y[k] - ym)
            x[0], x[1], x[2] = du[k], y[k], y[k - 1]
        err[j] = total / (n - 1) if math.isfinite(total) else np.inf
