/* The sampled direct MRAC (adaptive_ies.online.controller.OnlineController).
 *
 * One controller call per communication point t_k, the arithmetic of adaptive_ies.online.kernel.step_core
 * for the plain law (no faults ridden through: a non-finite input is an FMI error):
 *   r_k = K_r x_ref + u_ref;
 *   the reference model dx_r/dt = A_m x_r + B_m r + d_m + E_m w over [t_{k-1}, t_k], r and w linear,
 *   by the same DOPRI5 (Dormand-Prince 5(4), Hairer's PI step control, rtol, atol = 1e-2 rtol);
 *   xi_k = [r_k; phi(x_k); x_k; 1; w_k], e_k = x_k - x_r(t_k);
 *   Theta_k = Theta_c + a (Theta_{k-1} - Theta_c) - dt/2 (a G e_{k-1} xi_{k-1}^T + G e_k xi_k^T) on the
 *   adapted columns, a = exp(-sigma dt);
 *   u_k = Theta_k xi_k, held until t_{k+1}.
 * The modifications (adaptive_ies.control.modifications), compiled in where the law has them (MOD_*):
 *   e-modification: the leakage rate lambda = sigma + mu ||G e_a|| at both ends of the interval;
 *   dead-zone: each end's term of the trapezoid scaled by s(e_a) = max(0, 1 - 1/||e_a / e_0||);
 *   projection: the interval's mean rate (Theta_new - Theta_{k-1}) / dt projected block by block, then
 *   each block pulled back onto its ball (adaptive_ies.online.kernel.keep_in_balls);
 *   closed-loop reference model: dx_r/dt = ... - L (x - x_r), x linear from the last measurement to this one;
 *   augmented error: e_a = x - x_r - e_D, de_D/dt = A_m e_D (+ L e_D) + B_r K_D^T du with du = u_applied -
 *   u_{k-1} held over the interval, K_D by the trapezoid on Gamma_D du (B_r^T P_l e_a)^T.
 * The output u at t_k depends on the inputs at t_k (direct feedthrough): set the inputs, read u, then
 * call fmi2DoStep(t_k, h) with h the sample period the law was designed for.
 */
#define KA (NK > 0 ? NK : 1)
#define MQ (NM * NQ)
#define NUA (MOD_AUG * NM) /* the applied input (augmented error) */
/* value references: inputs, outputs, locals, parameters */
#define VR_X 0
#define VR_XREF (VR_X + NN)
#define VR_UREF (VR_XREF + NN)
#define VR_W (VR_UREF + NM)
#define VR_UA (VR_W + NK)
#define VR_U (VR_UA + NUA)
#define VR_XR (VR_U + NM)
#define VR_TH (VR_XR + NN)
#define VR_E (VR_TH + MQ)
#define VR_ED (VR_E + NN)
#define VR_KD (VR_ED + MOD_AUG * NN)
#define VR_L1 (VR_KD + MOD_AUG * NM * NM)
#if L1
#define VR_PAR (VR_L1 + 2 * NN + NM * NN + NM + L1ORD * NM)
#else
#define VR_PAR VR_L1
#endif
/* parameters, in par[] */
#define P_PERIOD 0
#define P_RTOL 1
#define P_SIGMA 2
#define P_USE_XR0 3
#define P_KR 4
#define P_G (P_KR + NM * NN)
#define P_AM (P_G + NM * NN)
#define P_BM (P_AM + NN * NN)
#define P_DM (P_BM + NN * NM)
#define P_EM (P_DM + NN)
#define P_TH0 (P_EM + NN * NK)
#define P_MASK (P_TH0 + MQ)
#define P_TC (P_MASK + NQ)
#define P_XR0 (P_TC + MQ)
/* the modifications' constants (sized 0 where the law has none) */
#define P_MU (P_XR0 + NN)
#define P_E0 (P_MU + MOD_EMOD)
#define P_RAD (P_E0 + MOD_DZ * NN)
#define P_PEPS (P_RAD + MOD_PROJ * 5)
#define P_TP (P_PEPS + MOD_PROJ)
#define P_LC (P_TP + MOD_PROJ * MQ)
#define P_GD (P_LC + MOD_CRM * NN * NN)
#define P_BR (P_GD + MOD_AUG * NM * NM)
#define P_PB (P_BR + MOD_AUG * NN * NM)
#define P_USEUA (P_PB + MOD_AUG * NN * NM)
#define P_MEND (P_USEUA + MOD_AUG)
#if L1
/* the L1 augmentation (adaptive_ies.control.l1.L1Design.packed): its states after the measured state */
#define NL1 (2 * NN + NM * NN + NM + L1ORD * NM) /* xhat, Thetahat, sigmahat, sigmahat_full, filter */
#define NZ1 (NN + NL1)
#define P_L1 P_MEND
#define P_LGAMMA (P_L1 + 0)
#define P_LTMAX (P_L1 + 1)
#define P_LSMAX (P_L1 + 2)
#define P_LEPS (P_L1 + 3)
#define P_LZETA (P_L1 + 4)
#define P_LPWC (P_L1 + 5)
#define P_LW (P_L1 + 6)
#define P_LPB (P_LW + NM)
#define P_LBM (P_LPB + NN * NM)
#define P_LPW (P_LBM + NN * NM)
#define P_LBP (P_LPW + NN * NN)
#define P_LTC (P_LBP + NM * NN)
#define NPAR (P_LTC + NM * NN + NM)
#else
#define NZ1 1
#define NPAR P_MEND
#endif
#define NVR (VR_PAR + NPAR)
#define NIN (2 * NN + NM + NK + NUA)
/* the law's state: t, started, has_e, x_r, Theta, r, e, xi, u, w, x (of the last call), e_D, K_D, the L1 states */
#define S_T 0
#define S_STARTED 1
#define S_HASE 2
#define S_XR 3
#define S_TH (S_XR + NN)
#define S_R (S_TH + MQ)
#define S_E (S_R + NM)
#define S_XI (S_E + NN)
#define S_U (S_XI + NQ)
#define S_W (S_U + NM)
#define S_XG (S_W + KA)
#define S_ED (S_XG + NN)
#define S_KD (S_ED + MOD_AUG * NN)
#define S_L1 (S_KD + MOD_AUG * NM * NM)
#define NS (S_L1 + NZ1)

typedef struct {
    const double *Am;
    double f0[NN], fs[NN];
#if MOD_CRM
    const double *L;
    double x0[NN], xs[NN]; /* x = x0 + dtk xs over the interval */
#endif
} Rhs;

/* adaptive_ies.simulation.kernel.reference_stage: reference_rhs, then crm_term */
static void ref_rhs(const void *ctx, const double *z, double dtk, double *out) {
    const Rhs *R = (const Rhs *)ctx;
    int i, j;
    for (i = 0; i < NN; i++) {
        double s = R->f0[i] + dtk * R->fs[i];
        for (j = 0; j < NN; j++) s += R->Am[i * NN + j] * z[j];
        out[i] = s;
    }
#if MOD_CRM
    {
        double xc[NN];
        for (j = 0; j < NN; j++) xc[j] = R->x0[j] + dtk * R->xs[j];
        for (i = 0; i < NN; i++) {
            double s = 0.0;
            for (j = 0; j < NN; j++) s += R->L[i * NN + j] * (xc[j] - z[j]);
            out[i] -= s;
        }
    }
#endif
}

#if L1 || MOD_PROJ
/* Lavretsky's projection on a block (adaptive_ies.control.projection.projection_block) */
static void projection_block(const double *theta, int tho, double *y, int yo, const double *tc, int tco, int rows,
                             int stride, int c0, int c1, double theta_max, double eps) {
    double s = 0.0, dy = 0.0, tm2, f;
    int a, c;
    for (a = 0; a < rows; a++)
        for (c = c0; c < c1; c++) {
            double d = theta[tho + a * stride + c] - tc[tco + a * stride + c];
            s += d * d;
            dy += d * y[yo + a * stride + c];
        }
    tm2 = theta_max * theta_max;
    f = ((1.0 + eps) * s - tm2) / (eps * tm2);
    if (f > 0.0 && dy > 0.0) {
        double k = f * dy / s;
        for (a = 0; a < rows; a++)
            for (c = c0; c < c1; c++) y[yo + a * stride + c] -= k * (theta[tho + a * stride + c] - tc[tco + a * stride + c]);
    }
}
#endif

#if MOD_PROJ
/* columns of block b of Theta: r, phi, x, bias, w (adaptive_ies.simulation.equations.block_width) */
static int block_width(int b) {
    return b == 0 ? NM : (b == 1 ? NP : (b == 2 ? NN : (b == 3 ? 1 : NQ - NM - NP - NN - 1)));
}

/* adaptive_ies.simulation.equations.project_blocks: the update y of Theta = th, block by block */
static void project_blocks(const double *par, const double *th, double *y) {
    const double eps = par[P_PEPS];
    int b, c0 = 0;
    for (b = 0; b < 5; b++) {
        int width = block_width(b);
        double radius = par[P_RAD + b];
        if (radius > 0.0 && width > 0) projection_block(th, 0, y, 0, par + P_TP, 0, NM, NQ, c0, c0 + width, radius, eps);
        c0 += width;
    }
}

/* adaptive_ies.online.kernel.keep_in_balls: each projected block pulled back onto its ball */
static void keep_in_balls(const double *par, double *th) {
    const double *tp = par + P_TP;
    int b, a, c, c0 = 0;
    for (b = 0; b < 5; b++) {
        int width = block_width(b);
        double radius = par[P_RAD + b];
        if (radius > 0.0 && width > 0) {
            double s = 0.0;
            for (a = 0; a < NM; a++)
                for (c = c0; c < c0 + width; c++) {
                    double d = th[a * NQ + c] - tp[a * NQ + c];
                    s += d * d;
                }
            if (s > radius * radius) {
                double k = radius / sqrt(s);
                for (a = 0; a < NM; a++)
                    for (c = c0; c < c0 + width; c++) {
                        int idx = a * NQ + c;
                        th[idx] = tp[idx] + k * (th[idx] - tp[idx]);
                    }
            }
        }
        c0 += width;
    }
}
#endif

#if L1

typedef struct {
    const double *par;
    const Rhs *ref;
    double xs[NN];
} L1Rhs;

/* z = [x; xhat; Thetahat; sigmahat; sigmahat_full; filter] between two calls, x linear
 * (the hook "online_rhs" of adaptive_ies.laws.l1, over adaptive_ies.laws.l1.l1_rhs_at) */
static void l1_rhs(const void *ctx, const double *z, double dtk, double *out) {
    const L1Rhs *L = (const L1Rhs *)ctx;
    const double *par = L->par, *Am = par + P_AM, *LW = par + P_LW, *PB = par + P_LPB, *BM = par + P_LBM;
    const double *TC = par + P_LTC;
    const int zl = NN, th = 2 * NN, sg = 2 * NN + NM * NN, sf = sg + NM, chi = sf + NN;
    const int piecewise = par[P_LPWC] != 0.0;
    const double gamma = par[P_LGAMMA], tmax = par[P_LTMAX], smax = par[P_LSMAX], eps = par[P_LEPS];
    const double zeta = par[P_LZETA];
    int i, j, a;
    for (j = 0; j < NN; j++) out[j] = L->xs[j];
    for (i = 0; i < NN; i++) {
        double s = L->ref->f0[i] + dtk * L->ref->fs[i];
        for (j = 0; j < NN; j++) s += Am[i * NN + j] * z[zl + j];
        out[zl + i] = s;
    }
    for (i = 0; i < NN; i++) {
        double s = z[sf + i];
        for (a = 0; a < NM; a++) {
            double eta = 0.0;
            if (!piecewise) {
                eta = z[sg + a];
                for (j = 0; j < NN; j++) eta += z[th + a * NN + j] * z[j];
            }
            s += BM[i * NM + a] * (z[chi + L1ORD * a] + eta);
        }
        out[zl + i] += s;
    }
    for (a = 0; a < NM; a++) {
        double s = 0.0;
        if (piecewise) {
            for (j = 0; j < NN; j++) out[th + a * NN + j] = 0.0;
            out[sg + a] = 0.0;
            continue;
        }
        for (i = 0; i < NN; i++) s += (z[zl + i] - z[i]) * PB[i * NM + a];
        for (j = 0; j < NN; j++) out[th + a * NN + j] = -s * z[j];
        out[sg + a] = -s;
        projection_block(z, th, out, th, TC, 0, 1, NN, a * NN, (a + 1) * NN, tmax, eps);
        if (smax > 0.0) projection_block(z, sg, out, sg, TC, NM * NN, 1, NM, a, a + 1, smax, eps);
        for (j = 0; j < NN; j++) out[th + a * NN + j] *= gamma;
        out[sg + a] *= smax > 0.0 ? gamma : 0.0;
    }
    for (i = 0; i < NN; i++) out[sf + i] = 0.0;
    for (a = 0; a < NM; a++) {
        double v = -z[sg + a], w = LW[a];
        for (j = 0; j < NN; j++) v -= z[th + a * NN + j] * z[j];
        if (L1ORD == 1) {
            out[chi + a] = w * (v - z[chi + a]);
        } else {
            int c = chi + 2 * a;
            out[c] = z[c + 1];
            out[c + 1] = w * w * (v - z[c]) - 2.0 * zeta * w * z[c + 1];
        }
    }
}

/* the piecewise-constant law at a call (adaptive_ies.laws.l1.l1_sample_at) */
static void l1_sample(const double *par, const double *x, double *zl) {
    const double *PW = par + P_LPW, *BP = par + P_LBP;
    const int sg = 2 * NN + NM * NN, sf = sg + NM;
    int i, j, a;
    if (par[P_LPWC] == 0.0) return;
    for (i = 0; i < NN; i++) {
        double acc = 0.0;
        for (j = 0; j < NN; j++) acc += PW[i * NN + j] * (zl[NN + j] - x[j]);
        zl[sf + i] = acc;
    }
    for (a = 0; a < NM; a++) {
        double acc = 0.0;
        for (i = 0; i < NN; i++) acc += BP[a * NN + i] * zl[sf + i];
        zl[sg + a] = acc;
    }
}
#endif

/* adaptive_ies.simulation.equations.dead_zone_scale: the dead-zone's factor at the error e_a */
static double dead_zone_scale(const double *par, const double *ea) {
#if MOD_DZ
    double rho2 = 0.0;
    int i;
    for (i = 0; i < NN; i++) {
        double v = ea[i] * par[P_E0 + i];
        rho2 += v * v;
    }
    if (rho2 <= 1.0) return 0.0;
    return 1.0 - 1.0 / sqrt(rho2);
#else
    (void)par; (void)ea;
    return 1.0;
#endif
}

/* adaptive_ies.simulation.equations.leak_rate: sigma + mu ||G e_a|| */
static double leak_rate(const double *par, const double *ge) {
    const double sigma = par[P_SIGMA];
    double lam = sigma != 0.0 ? sigma : 0.0;
#if MOD_EMOD
    double g2 = 0.0;
    int a;
    for (a = 0; a < NM; a++) g2 += ge[a] * ge[a];
    lam += par[P_MU] * sqrt(g2);
#else
    (void)ge;
#endif
    return lam;
}

#if MOD_AUG
/* adaptive_ies.simulation.equations.pb_error: (B_r^T P_l e_a)_b */
static double pb_error(const double *par, const double *ea, int b) {
    double v = 0.0;
    int i;
    for (i = 0; i < NN; i++) v += par[P_PB + i * NM + b] * ea[i];
    return v;
}

/* adaptive_ies.simulation.equations.gd_du: (Gamma_D du)_a */
static double gd_du(const double *par, const double *du, int a) {
    double g = 0.0;
    int c;
    for (c = 0; c < NM; c++) g += par[P_GD + a * NM + c] * du[c];
    return g;
}

/* adaptive_ies.simulation.equations.kd_input: (B_r K_D^T du)_i */
static double kd_input(const double *par, const double *kd, const double *du, int i) {
    double s = 0.0;
    int a, c;
    for (a = 0; a < NM; a++) {
        double kdu = 0.0;
        for (c = 0; c < NM; c++) kdu += kd[c * NM + a] * du[c];
        s += par[P_BR + i * NM + a] * kdu;
    }
    return s;
}
#endif

/* adaptive_ies.simulation.equations.adaptation_error: x - x_r (- e_D with the augmented error) */
static void adaptation_error(const double *x, const double *S, double *ea) {
    int i;
    for (i = 0; i < NN; i++) {
        double v = x[i] - S[S_XR + i];
#if MOD_AUG
        v -= S[S_ED + i];
#endif
        ea[i] = v;
    }
}

/* adaptive_ies.simulation.equations.gain_error: G e (m x n times n) */
static void gain_error(const double *G, const double *ea, double *out) {
    int a, i;
    for (a = 0; a < NM; a++) {
        double s = 0.0;
        for (i = 0; i < NN; i++) s += G[a * NN + i] * ea[i];
        out[a] = s;
    }
}

static int adaptive_law(const double *par) {
    int i, any_mask = 0, any_g = 0;
    for (i = 0; i < NQ; i++) any_mask |= par[P_MASK + i] != 0.0;
    for (i = 0; i < NM * NN; i++) any_g |= par[P_G + i] != 0.0;
    return any_mask && any_g;
}

static void law_step(const double *par, double *S, double t, const double *x, const double *xref,
                     const double *uref, const double *w, const double *ua) {
    const double *Kr = par + P_KR, *G = par + P_G, *Bm = par + P_BM, *dm = par + P_DM, *Em = par + P_EM;
    const double *mask = par + P_MASK, *tc = par + P_TC;
    double r[NM], xi[NQ], ea[NN], g0[NM], ge[NM];
    int started = S[S_STARTED] != 0.0, a, i, j, c;
    double dt = started ? t - S[S_T] : 0.0;
    int adapting, l1_done = 0;
#if MOD_AUG
    double du[NM], v0[NM];
    for (a = 0; a < NM; a++) du[a] = (par[P_USEUA] != 0.0 && started) ? ua[a] - S[S_U + a] : 0.0;
#else
    (void)ua;
#endif
    for (a = 0; a < NM; a++) {
        double s = uref[a];
        for (j = 0; j < NN; j++) s += Kr[a * NN + j] * xref[j];
        r[a] = s;
    }
    if (!started) {
        for (j = 0; j < NN; j++) S[S_XR + j] = par[P_USE_XR0] != 0.0 ? par[P_XR0 + j] : x[j];
        for (i = 0; i < MQ; i++) S[S_TH + i] = par[P_TH0 + i];
    }
    if (started && dt > 0.0) {
        Rhs R;
        double rs[NM], w0[KA], ws[KA];
        R.Am = par + P_AM;
#if MOD_CRM
        R.L = par + P_LC;
        for (j = 0; j < NN; j++) { /* x from the last measurement, linear to this one */
            R.x0[j] = S[S_XG + j];
            R.xs[j] = (x[j] - R.x0[j]) / dt;
        }
#endif
        for (a = 0; a < NM; a++) rs[a] = r[a] - S[S_R + a];
        for (j = 0; j < NK; j++) {
            w0[j] = S[S_W + j];
            ws[j] = w[j] - S[S_W + j];
        }
        for (i = 0; i < NN; i++) {
            double s = dm[i];
            for (a = 0; a < NM; a++) s += Bm[i * NM + a] * S[S_R + a];
            for (j = 0; j < NK; j++) s += Em[i * NK + j] * w0[j];
            R.f0[i] = s;
            s = 0.0;
            for (a = 0; a < NM; a++) s += Bm[i * NM + a] * rs[a];
            for (j = 0; j < NK; j++) s += Em[i * NK + j] * ws[j];
            R.fs[i] = s / dt;
        }
        integrate(ref_rhs, &R, S + S_XR, NN, dt, par[P_RTOL], 1e-2 * par[P_RTOL]);
#if L1
        if (S[S_HASE] != 0.0) { /* from the last measurement, linear to this one */
            L1Rhs L;
            double *zl = S + S_L1;
            L.par = par;
            L.ref = &R;
            for (j = 0; j < NN; j++) {
                double x0 = S[S_XG + j];
                zl[j] = x0;
                L.xs[j] = (x[j] - x0) / dt;
            }
            integrate(l1_rhs, &L, zl, NZ1, dt, par[P_RTOL], 1e-2 * par[P_RTOL]);
            l1_done = 1;
        }
#endif
#if MOD_AUG
        for (i = 0; i < NN; i++) {
            R.f0[i] = kd_input(par, S + S_KD, du, i);
            R.fs[i] = 0.0;
#if MOD_CRM
            R.x0[i] = 0.0; /* the closed-loop term becomes + L e_D */
            R.xs[i] = 0.0;
#endif
        }
        integrate(ref_rhs, &R, S + S_ED, NN, dt, par[P_RTOL], 1e-2 * par[P_RTOL]);
#endif
    }
    for (j = 0; j < NK; j++) S[S_W + j] = w[j];
    adapting = adaptive_law(par) && dt > 0.0 && S[S_HASE] != 0.0;
    for (a = 0; a < NM; a++) xi[a] = r[a];
    features(x, xi + NM);
    for (j = 0; j < NN; j++) xi[NM + NP + j] = x[j];
    xi[NM + NP + NN] = 1.0;
    for (j = 0; j < NK; j++) xi[NM + NP + NN + 1 + j] = w[j];
    if (adapting) {
        double s0, s1, lam0, lam1, a_leak, h = 0.5 * dt;
#if MOD_PROJ
        double old[MQ], Y[MQ];
#endif
        for (i = 0; i < NN; i++) ea[i] = S[S_E + i];
        s0 = dead_zone_scale(par, ea);
        gain_error(G, ea, g0);
        lam0 = leak_rate(par, g0);
#if MOD_AUG
        for (a = 0; a < NM; a++) v0[a] = pb_error(par, ea, a);
#endif
        adaptation_error(x, S, ea);
        s1 = dead_zone_scale(par, ea);
        gain_error(G, ea, ge);
        lam1 = leak_rate(par, ge);
        a_leak = exp(-(0.5 * (lam0 * s0 + lam1 * s1)) * dt);
#if MOD_PROJ
        for (i = 0; i < MQ; i++) old[i] = S[S_TH + i];
#endif
        for (a = 0; a < NM; a++) {
            double g0a = (s0 * g0[a]) * (a_leak * h);
            double g1a = (s1 * ge[a]) * h;
            for (c = 0; c < NQ; c++) {
                if (mask[c] != 0.0) {
                    int kk = S_TH + a * NQ + c;
                    double tcv = tc[a * NQ + c];
                    S[kk] = (tcv + a_leak * (S[kk] - tcv)) - (g0a * S[S_XI + c] + g1a * xi[c]);
                }
            }
        }
#if MOD_PROJ
        for (i = 0; i < MQ; i++) { /* the interval's mean rate, projected */
            Y[i] = (S[S_TH + i] - old[i]) / dt;
            S[S_TH + i] = old[i];
        }
        project_blocks(par, S + S_TH, Y);
        for (i = 0; i < MQ; i++) S[S_TH + i] += dt * Y[i];
        keep_in_balls(par, S + S_TH);
#endif
#if MOD_AUG
        { /* K_D by the trapezoid rule, du held over the interval */
            int b;
            for (b = 0; b < NM; b++) {
                double v1 = pb_error(par, ea, b);
                for (a = 0; a < NM; a++) S[S_KD + a * NM + b] += h * gd_du(par, du, a) * (v0[b] + v1);
            }
        }
#endif
    } else {
        adaptation_error(x, S, ea);
    }
#if L1
    {
        double *zl = S + S_L1;
        for (j = 0; j < NN; j++) {
            zl[j] = x[j];
            if (!l1_done) zl[NN + j] = x[j]; /* the first call: the predictor starts at x */
        }
        l1_sample(par, x, zl);
    }
#else
    (void)l1_done;
#endif
    for (j = 0; j < NN; j++) S[S_E + j] = ea[j];
    for (j = 0; j < NN; j++) S[S_XG + j] = x[j];
    for (c = 0; c < NQ; c++) S[S_XI + c] = xi[c];
    S[S_HASE] = 1.0;
    for (a = 0; a < NM; a++) {
        double s = 0.0;
        for (c = 0; c < NQ; c++) s += S[S_TH + a * NQ + c] * xi[c];
#if L1
        s += S[S_L1 + 3 * NN + NM * NN + NM + L1ORD * a]; /* the filter's output u_ad */
#endif
        S[S_U + a] = s;
        S[S_R + a] = r[a];
    }
    S[S_T] = t;
    S[S_STARTED] = 1.0;
}

/* ---- the hooks of the FMI functions ---- */
#define LAW_KIND 1u
#define LAW_PERIOD(par) ((par)[P_PERIOD])
#define DIVERGED_HINT "the sampled loop diverged: lower the adaptation gain or sample faster"

static void law_reset(const double *par, double *S) {
    memcpy(S + S_TH, par + P_TH0, sizeof(double) * MQ);
}

/* the controller call at t with the inputs: S (a copy of the committed state) becomes the call's */
static void law_evaluate(const double *par, double *S, const double *in, double t) {
    law_step(par, S, t, in + VR_X, in + VR_XREF, in + VR_UREF, in + VR_W, in + VR_UA);
}

/* fmi2DoStep(t, h) commits the call at t; the law has nothing to advance over [t, t + h] */
static void law_commit(const double *par, double *S, const double *in, double t, double h) {
    (void)par; (void)S; (void)in; (void)t; (void)h;
}

static double law_get(const double *S, unsigned int v) {
    if (v < VR_XR) return S[S_U + (v - VR_U)];
    if (v < VR_TH) return S[S_XR + (v - VR_XR)];
    if (v < VR_E) return S[S_TH + (v - VR_TH)];
    if (v < VR_ED) return S[S_E + (v - VR_E)];
    if (v < VR_KD) return S[S_ED + (v - VR_ED)];
    if (v < VR_L1) return S[S_KD + (v - VR_KD)];
    return S[S_L1 + NN + (v - VR_L1)]; /* the L1 states after the measured state */
}

static const char *law_check(const double *par) {
    if (!(par[P_PERIOD] > 0.0)) return "sample_period must be > 0 s";
    if (!(par[P_RTOL] >= 1e-14 && par[P_RTOL] <= 1e-3)) return "rtol must lie in [1e-14, 1e-3]";
    if (!(par[P_SIGMA] >= 0.0)) return "sigma must be >= 0";
#if MOD_EMOD
    if (!(par[P_MU] >= 0.0)) return "e_modification must be >= 0";
#endif
#if MOD_DZ
    {
        int i;
        for (i = 0; i < NN; i++)
            if (!(par[P_E0 + i] > 0.0)) return "dead_zone_inv must be > 0 for every state";
    }
#endif
#if MOD_PROJ
    {
        int b;
        for (b = 0; b < 5; b++)
            if (!(par[P_RAD + b] >= 0.0)) return "proj_radius must be >= 0 (0: the block is not projected)";
        if (!(par[P_PEPS] > 0.0 && par[P_PEPS] <= 1.0)) return "proj_eps must lie in (0, 1]";
    }
#endif
#if MOD_AUG
    if (!(par[P_USEUA] == 0.0 || par[P_USEUA] == 1.0)) return "use_u_applied must be 0 or 1";
#endif
    return NULL;
}
