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
 * The output u at t_k depends on the inputs at t_k (direct feedthrough): set the inputs, read u, then
 * call fmi2DoStep(t_k, h) with h the sample period the law was designed for.
 */
#define KA (NK > 0 ? NK : 1)
#define MQ (NM * NQ)
/* value references: inputs, outputs, locals, parameters */
#define VR_X 0
#define VR_XREF (VR_X + NN)
#define VR_UREF (VR_XREF + NN)
#define VR_W (VR_UREF + NM)
#define VR_U (VR_W + NK)
#define VR_XR (VR_U + NM)
#define VR_TH (VR_XR + NN)
#define VR_E (VR_TH + MQ)
#define VR_PAR (VR_E + NN)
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
#define NPAR (P_XR0 + NN)
#define NVR (VR_PAR + NPAR)
#define NIN (2 * NN + NM + NK)
/* the law's state: t, started, has_e, x_r, Theta, r, e, xi, u, w (of the last call) */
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
#define NS (S_W + KA)

typedef struct {
    const double *Am;
    double f0[NN], fs[NN];
} Rhs;

static void ref_rhs(const void *ctx, const double *z, double dtk, double *out) {
    const Rhs *R = (const Rhs *)ctx;
    int i, j;
    for (i = 0; i < NN; i++) {
        double s = R->f0[i] + dtk * R->fs[i];
        for (j = 0; j < NN; j++) s += R->Am[i * NN + j] * z[j];
        out[i] = s;
    }
}

static int adaptive_law(const double *par) {
    int i, any_mask = 0, any_g = 0;
    for (i = 0; i < NQ; i++) any_mask |= par[P_MASK + i] != 0.0;
    for (i = 0; i < NM * NN; i++) any_g |= par[P_G + i] != 0.0;
    return any_mask && any_g;
}

static void law_step(const double *par, double *S, double t, const double *x, const double *xref,
                     const double *uref, const double *w) {
    const double *Kr = par + P_KR, *G = par + P_G, *Bm = par + P_BM, *dm = par + P_DM, *Em = par + P_EM;
    const double *mask = par + P_MASK, *tc = par + P_TC;
    const double sigma = par[P_SIGMA];
    double r[NM], xi[NQ], ea[NN], g0[NM], ge[NM];
    int started = S[S_STARTED] != 0.0, a, i, j, c;
    double dt = started ? t - S[S_T] : 0.0;
    int adapting;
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
    }
    for (j = 0; j < NK; j++) S[S_W + j] = w[j];
    adapting = adaptive_law(par) && dt > 0.0 && S[S_HASE] != 0.0;
    for (a = 0; a < NM; a++) xi[a] = r[a];
    features(x, xi + NM);
    for (j = 0; j < NN; j++) xi[NM + NP + j] = x[j];
    xi[NM + NP + NN] = 1.0;
    for (j = 0; j < NK; j++) xi[NM + NP + NN + 1 + j] = w[j];
    if (adapting) {
        const double s0 = 1.0, s1 = 1.0; /* no dead-zone */
        double lam0, lam1, a_leak, h = 0.5 * dt;
        for (i = 0; i < NN; i++) ea[i] = S[S_E + i];
        for (a = 0; a < NM; a++) {
            double s = 0.0;
            for (i = 0; i < NN; i++) s += G[a * NN + i] * ea[i];
            g0[a] = s;
        }
        lam0 = sigma != 0.0 ? sigma : 0.0;
        for (i = 0; i < NN; i++) ea[i] = x[i] - S[S_XR + i];
        for (a = 0; a < NM; a++) {
            double s = 0.0;
            for (i = 0; i < NN; i++) s += G[a * NN + i] * ea[i];
            ge[a] = s;
        }
        lam1 = sigma != 0.0 ? sigma : 0.0;
        a_leak = exp(-(0.5 * (lam0 * s0 + lam1 * s1)) * dt);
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
    } else {
        for (i = 0; i < NN; i++) ea[i] = x[i] - S[S_XR + i];
    }
    for (j = 0; j < NN; j++) S[S_E + j] = ea[j];
    for (c = 0; c < NQ; c++) S[S_XI + c] = xi[c];
    S[S_HASE] = 1.0;
    for (a = 0; a < NM; a++) {
        double s = 0.0;
        for (c = 0; c < NQ; c++) s += S[S_TH + a * NQ + c] * xi[c];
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
    law_step(par, S, t, in + VR_X, in + VR_XREF, in + VR_UREF, in + VR_W);
}

/* fmi2DoStep(t, h) commits the call at t; the law has nothing to advance over [t, t + h] */
static void law_commit(const double *par, double *S, const double *in, double t, double h) {
    (void)par; (void)S; (void)in; (void)t; (void)h;
}

static double law_get(const double *S, unsigned int v) {
    if (v < VR_XR) return S[S_U + (v - VR_U)];
    if (v < VR_TH) return S[S_XR + (v - VR_XR)];
    if (v < VR_E) return S[S_TH + (v - VR_TH)];
    return S[S_E + (v - VR_E)];
}

static const char *law_check(const double *par) {
    if (!(par[P_PERIOD] > 0.0)) return "sample_period must be > 0 s";
    if (!(par[P_RTOL] >= 1e-14 && par[P_RTOL] <= 1e-3)) return "rtol must lie in [1e-14, 1e-3]";
    if (!(par[P_SIGMA] >= 0.0)) return "sigma must be >= 0";
    return NULL;
}
