/* The plant dx/dt = A x + B u + D + B_r theta_nl phi(x) with the input held over each communication
 * step (adaptive_ies.online.sampled.PlantStepper): integrated from t to t + h by the same DOPRI5 as the
 * package's sampled loops (rtol, atol). The output x at t is the state (no direct feedthrough).
 */
/* value references: inputs u, outputs x, parameters */
#define VR_U 0
#define VR_X (VR_U + NM)
#define VR_PAR (VR_X + NN)
#define P_RTOL 0
#define P_ATOL 1
#define P_A 2
#define P_B (P_A + NN * NN)
#define P_D (P_B + NN * NM)
#define P_BT (P_D + NN)
#define P_X0 (P_BT + NN * NP)
#define NPAR (P_X0 + NN)
#define NVR (VR_PAR + NPAR)
#define NIN NM
/* state: t, started, x */
#define S_X 2
#define NS (S_X + NN)

typedef struct {
    const double *par;
    const double *u;
} PlantRhs;

static void plant_rhs(const void *ctx, const double *z, double dtk, double *out) {
    const PlantRhs *R = (const PlantRhs *)ctx;
    const double *A = R->par + P_A, *B = R->par + P_B, *D = R->par + P_D, *BT = R->par + P_BT;
    double phi[NP > 0 ? NP : 1];
    int i, j, a, c;
    (void)dtk;
    if (HAS_NL) features(z, phi);
    for (i = 0; i < NN; i++) {
        double s = D[i];
        for (j = 0; j < NN; j++) s += A[i * NN + j] * z[j];
        for (a = 0; a < NM; a++) s += B[i * NM + a] * R->u[a];
        if (HAS_NL)
            for (c = 0; c < NP; c++) s += BT[i * NP + c] * phi[c];
        out[i] = s;
    }
}

/* ---- the hooks of the FMI functions ---- */
#define LAW_KIND 2u
#define LAW_PERIOD(par) 0.0
#define DIVERGED_HINT "the plant diverged"

static void law_reset(const double *par, double *S) {
    memcpy(S + S_X, par + P_X0, sizeof(double) * NN);
}

static void law_evaluate(const double *par, double *S, const double *in, double t) {
    (void)par; (void)S; (void)in; (void)t;
}

/* fmi2DoStep(t, h): the state over [t, t + h] with u held */
static void law_commit(const double *par, double *S, const double *in, double t, double h) {
    PlantRhs R;
    R.par = par;
    R.u = in + VR_U;
    integrate(plant_rhs, &R, S + S_X, NN, h, par[P_RTOL], par[P_ATOL]);
    S[0] = t + h;
    S[1] = 1.0;
}

static double law_get(const double *S, unsigned int v) {
    return S[S_X + (v - VR_X)];
}

static const char *law_check(const double *par) {
    if (!(par[P_RTOL] > 0.0 && par[P_ATOL] > 0.0)) return "rtol and atol must be > 0";
    return NULL;
}
