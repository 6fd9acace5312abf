"""C source of the compiled NMPC's QP solver (private helper of :mod:`sharedenv.control.nmpc.kernel`).

The least-distance QP of one real-time iteration, min ½|z|² s.t. bl ≤ z_i ≤ bu (i < NV, simple bounds) and bl ≤ M z
≤ bu (general rows), is solved by DAQP's dual active-set method (Arnström, Bemporad & Axehill, "A dual active-set
solver for embedded quadratic programming using recursive LDLᵀ updates", IEEE TAC 67(8), 2022). This file
transcribes the path that ``daqp_quadprog`` of DAQP v0.5.0 (the version the casadi wheel ships as ``libdaqp.so``;
MIT licence, © 2022 Daniel Arnström, reproduced in the C source) takes for this problem: H = f = NULL, no soft or
binary constraints, no proximal iterations. Every floating-point operation is DAQP's, in DAQP's order, so the solver
returns the library's bits (x, λ, exit flag and iteration count; tested against ``libdaqp.so`` on the QPs of random
problems with perturbed bounds, working sets and settings).

What differs is only what the arithmetic does not see:

* the workspace is static and reused (DAQP allocates and frees it in every call; M alone is 130 kB, which
  glibc maps and unmaps each time). Like the kernel's work arrays it is shared by the controllers of one
  configuration, which the library's GIL-keeping calls serialise; no solve reads what an earlier one left (the
  copy of M is +0 outside the patterns again after a dense solve);
* the copy of M is normalised in the same pass that copies it;
* the rows of M are read only where they can be non-zero: row g of the rate block has columns [g, N), every
  other row columns [0, N), and the soft rows one slack column (see the kernel's M). The entries skipped are
  exact zeros of the kernel's output, every sum they would enter starts at +0 (so adding ±0 never changes it,
  and no sum is −0), and products with them are skipped only while M, u and λ* are finite (else the dense loop
  runs, as DAQP's would). The copy holds +0 there, DAQP's 0 · scaling, for the reads of single entries;
* the simple bounds that lead the working set (the cold set: every slack at its lower bound, added first) are
  unit rows: their rows of L are +0 and their D is 1, which is what DAQP's recursive update computes for them
  (each addition's products are ±0, every difference +0 − ±0 = +0) and keeps through removals (an update adds
  +0 · w). They are added without arithmetic, and the substitutions skip their +0 entries wherever the sum
  they would enter is non-zero and the other factors are finite (x − ±0 = x for every x ≠ 0; at a zero sum the
  terms run, so signed zeros come out as DAQP's).

The entries are ``nmpc_ldp_solve(res, qp, settings)``, called by ``sharedenv_nmpc_solve`` with the job's DAQP
structs (layout of :mod:`sharedenv.control.nmpc.daqp`), and ``sharedenv_nmpc_ldp`` (the same, exported for the
tests).
"""

LDP_SOURCE = r"""
/* ---- DAQP v0.5.0's dual active-set method for the LDP of this kernel (see sharedenv/control/nmpc/ldp.py) ----

   Transcribed from DAQP (https://github.com/darnstrom/daqp), under its licence:

   MIT License

   Copyright (c) 2022 Daniel Arnström

   Permission is hereby granted, free of charge, to any person obtaining a copy
   of this software and associated documentation files (the "Software"), to deal
   in the Software without restriction, including without limitation the rights
   to use, copy, modify, merge, publish, distribute, sublicense, and/or sell
   copies of the Software, and to permit persons to whom the Software is
   furnished to do so, subject to the following conditions:

   The above copyright notice and this permission notice shall be included in all
   copies or substantial portions of the Software.

   THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR
   IMPLIED, INCLUDING BUT NOT LIMITED TO THE WARRANTIES OF MERCHANTABILITY,
   FITNESS FOR A PARTICULAR PURPOSE AND NONINFRINGEMENT. IN NO EVENT SHALL THE
   AUTHORS OR COPYRIGHT HOLDERS BE LIABLE FOR ANY CLAIM, DAMAGES OR OTHER
   LIABILITY, WHETHER IN AN ACTION OF CONTRACT, TORT OR OTHERWISE, ARISING FROM,
   OUT OF OR IN CONNECTION WITH THE SOFTWARE OR THE USE OR OTHER DEALINGS IN THE
   SOFTWARE. */
typedef struct { int n, m, ms; double* H; double* f; double* A; double* bupper; double* blower; int* sense; }
  daqp_problem;
typedef struct { double primal_tol, dual_tol, zero_tol, pivot_tol, progress_tol; int cycle_tol, iter_limit;
                 double fval_bound, eps_prox, eta_prox, rho_soft, rel_subopt, abs_subopt; } daqp_settings;
typedef struct { double* x; double* lam; double fval, soft_slack; int exitflag, iter, nodes;
                 double solve_time, setup_time; } daqp_result;

#define LDP_EMPTY (-1)
#define LDP_N NV                       /* variables (all with simple bounds) */
#define LDP_M MT                       /* constraints: NV simple, then MA general rows */
#define ARSUM(x) ((x) * ((x) + 1) / 2)
#define IS_ACTIVE(x) (w.sense[x] & 1)
#define SET_ACTIVE(x) (w.sense[x] |= 1)
#define SET_INACTIVE(x) (w.sense[x] &= ~1)
#define IS_LOWER(x) (w.sense[x] & 2)
#define SET_LOWER(x) (w.sense[x] |= 2)
#define SET_UPPER(x) (w.sense[x] &= ~2)
#define IS_IMMUTABLE(x) (w.sense[x] & 4)
#define IS_SIMPLE(x) ((x) < LDP_N)

static struct {
  const daqp_settings* s;
  double M[MA * NV];                 /* normalised rows; +0 outside a row's pattern, as DAQP's 0·scaling */
  double scaling[LDP_M], dupper[LDP_M], dlower[LDP_M];
  int sense[LDP_M];
  double lam_a[LDP_N + 1], lam_b[LDP_N + 1];
  double* lam; double* lam_star;     /* swapped by add_infeasible, as DAQP swaps its pointers */
  int WS[LDP_N + 1];
  double D[LDP_N + 1], xldl[LDP_N + 1], zldl[LDP_N + 1];
  double L[(LDP_N + 1) * (LDP_N + 2) / 2];
  double u[LDP_N];                   /* DAQP's x is u */
  int n_active, sing_ind, reuse_ind, iterations;
  double fval, soft_slack;
  int dense;                         /* M has a non-finite entry: every row is copied and read whole */
  int dirty;                         /* a dense solve wrote M outside the patterns (they hold +0 otherwise) */
  int p;                             /* the first p rows of L are +0 below the diagonal, their D is 1 (unit rows
                                        added before any other; never in a dense solve) */
} w;

/* columns where row g of the general block can be non-zero: [row_lo(g), N), then row_slack(g) if >= 0 */
static inline int row_lo(int g) { return g < N ? g : 0; }
static inline int row_slack(int g) {
  return (g >= N && g < 5 * N) ? (g < 3 * N ? N + (g - N) % N : 2 * N + (g - 3 * N) % N) : -1;
}

static double row_dot(const double* a, int ga, const double* b, int gb) {   /* sum_j a[j] b[j], j ascending */
  double sum = 0;
  if (w.dense) { for (int j = 0; j < LDP_N; j++) sum += a[j] * b[j]; return sum; }
  const int la = row_lo(ga), lb = row_lo(gb), sa = row_slack(ga);
  for (int j = la > lb ? la : lb; j < N; j++) sum += a[j] * b[j];
  if (sa >= 0 && sa == row_slack(gb)) sum += a[sa] * b[sa];
  return sum;
}

static void ldp_reset(void) { w.sing_ind = LDP_EMPTY; w.n_active = 0; w.reuse_ind = 0; w.p = 0; }

static void ldp_add_constraint(int add_ind, double lam);
static void ldp_remove_constraint(int rm_ind);

static void update_LDL_add(int add_ind) {
  w.sing_ind = LDP_EMPTY;
  int i, j, disp, id;
  const int new_L_start = ARSUM(w.n_active);
  int ns_active = 0;
  double sum;
  const double* Mi = IS_SIMPLE(add_ind) ? NULL : w.M + NV * (add_ind - LDP_N);
  const int gi = add_ind - LDP_N;
  if (Mi == NULL) sum = 1;
  else sum = row_dot(Mi, gi, Mi, gi);
  w.D[w.n_active] = sum;
  if (w.n_active == 0) {                         /* DAQP: no singularity test here */
    if (Mi == NULL && !w.dense) w.p = 1;
    return;
  }
  if (Mi == NULL && w.n_active == w.p && !w.dense) {   /* unit rows only: the new row of L is +0, D stays 1 */
    memset(w.L + new_L_start, 0, w.n_active * sizeof(double));
    w.p++;
    goto check;
  }
  for (i = 0; i < w.n_active; i++) {
    id = w.WS[i];
    if (IS_SIMPLE(id)) {
      j = (IS_SIMPLE(add_ind) && add_ind > id) ? add_ind : id;
      sum = (Mi == NULL) ? 0 : Mi[j];
    } else {
      const double* Mk = w.M + NV * (id - LDP_N);
      if (Mi == NULL) sum = Mk[add_ind];
      else sum = row_dot(Mk, id - LDP_N, Mi, gi);
    }
    w.L[new_L_start + i] = sum;
  }
  int fin = 1;                                   /* the l_j so far are finite */
  for (i = 0, disp = 0; i < w.n_active; i++) {  /* forward substitution l <- L \ (Mk m) */
    sum = w.L[new_L_start + i];
    if (i < w.p && fin && sum != 0) disp += i;   /* a +0 row: each sum - (+0 · l_j) is sum */
    else for (j = 0; j < i; j++) sum -= w.L[disp++] * w.L[new_L_start + j];
    w.L[new_L_start + i] = sum;
    disp++;
    if (!isfinite(sum)) fin = 0;
  }
  sum = w.D[w.n_active];
  for (i = 0, disp = new_L_start; i < w.n_active; i++, disp++) {
    const double tmp = w.L[disp];
    w.L[disp] /= w.D[i];
    sum -= tmp * w.L[disp];
  }
  w.D[w.n_active] = sum;
check:
  if (w.D[w.n_active] < w.s->zero_tol || (w.n_active >= LDP_N + ns_active)) {
    w.sing_ind = w.n_active;
    w.D[w.n_active] = 0;
    if (w.p > w.n_active) w.p = w.n_active;      /* a zero D is no unit row */
  }
}

static void update_LDL_remove(int rm_ind) {
  if (w.n_active == rm_ind + 1) return;
  int i, j, r, old_disp, new_disp, w_count, n_update = w.n_active - rm_ind - 1;
  double* wv = &w.zldl[rm_ind];
  new_disp = ARSUM(rm_ind);
  old_disp = new_disp + (rm_ind + 1);
  w_count = 0;
  for (i = rm_ind + 1; i < w.n_active; old_disp++, new_disp++, i++)
    for (j = 0; j < i; j++) {
      if (j != rm_ind) w.L[new_disp++] = w.L[old_disp++];
      else wv[w_count++] = w.L[old_disp++];
    }
  double p, beta, dbar, alpha = w.D[rm_ind];
  old_disp = ARSUM(rm_ind) + rm_ind;
  for (j = 0, i = rm_ind + 1;; j++, i++) {
    p = wv[j];
    dbar = w.D[i] + alpha * p * p;
    w.D[i - 1] = dbar;
    if (j == n_update) break;
    beta = p * alpha / dbar;
    alpha = w.D[i] * alpha / dbar;
    old_disp += i;
    for (r = j + 1, new_disp = old_disp + j; r < n_update; r++) {
      wv[r] -= p * w.L[new_disp];
      w.L[new_disp] += beta * wv[r];
      new_disp += rm_ind + r + 1;
    }
  }
}

static void pivot_last(void) {
  const int rm_ind = w.n_active - 2;
  if (w.n_active > 1 && w.D[rm_ind] < w.s->pivot_tol && w.D[rm_ind] < w.D[w.n_active - 1]) {
    const int ind_old = w.WS[rm_ind];
    const double lam_old = w.lam[rm_ind];
    ldp_remove_constraint(rm_ind);
    if (w.sing_ind != LDP_EMPTY) return;
    ldp_add_constraint(ind_old, lam_old);
  }
}

static void ldp_remove_constraint(int rm_ind) {
  if (rm_ind < w.p) w.p--;                       /* the later unit rows stay +0 (their updates add +0 · w) */
  SET_INACTIVE(w.WS[rm_ind]);
  update_LDL_remove(rm_ind);
  (w.n_active)--;
  for (int i = rm_ind; i < w.n_active; i++) { w.WS[i] = w.WS[i + 1]; w.lam[i] = w.lam[i + 1]; }
  if (rm_ind < w.reuse_ind) w.reuse_ind = rm_ind;
  if (w.n_active > 0 && w.D[w.n_active - 1] < w.s->zero_tol) {
    w.sing_ind = w.n_active - 1;
    w.D[w.n_active - 1] = 0;
  } else pivot_last();
}

static void ldp_add_constraint(int add_ind, double lam) {
  SET_ACTIVE(add_ind);
  update_LDL_add(add_ind);
  w.WS[w.n_active] = add_ind;
  w.lam[w.n_active] = lam;
  w.n_active++;
  pivot_last();
}

static void compute_primal_and_fval(void) {
  int i, j;
  double fval = 0;
  for (j = 0; j < LDP_N; j++) w.u[j] = 0;
  w.soft_slack = 0;
  for (i = 0; i < w.n_active; i++) {
    const int id = w.WS[i];
    if (IS_SIMPLE(id)) w.u[id] -= w.lam_star[i];
    else {
      const int g = id - LDP_N;
      const double* Mk = w.M + NV * g;
      const double ls = w.lam_star[i];
      if (w.dense || !isfinite(ls)) { for (j = 0; j < LDP_N; j++) w.u[j] -= Mk[j] * ls; }
      else {
        const int s = row_slack(g);
        for (j = row_lo(g); j < N; j++) w.u[j] -= Mk[j] * ls;
        if (s >= 0) w.u[s] -= Mk[s] * ls;
      }
    }
  }
  fval = fval * w.s->rho_soft;
  w.soft_slack = fval;
  for (j = 0; j < LDP_N; j++) fval += w.u[j] * w.u[j];
  w.fval = fval;
}

static int add_infeasible(void) {
  int j, k;
  const double ep = -w.s->primal_tol;
  double min_val = ep, Mu, min_cand;
  int isupper = 0, add_ind = LDP_EMPTY;
  for (j = 0; j < LDP_N; j++) {
    if (w.sense[j] & 5) continue;
    Mu = w.u[j];
    min_cand = w.dupper[j] - Mu;
    if (min_cand < min_val && min_cand < ep * w.scaling[j]) { add_ind = j; isupper = 1; min_val = min_cand; }
    else {
      min_cand = Mu - w.dlower[j];
      if (min_cand < min_val && min_cand < ep * w.scaling[j]) { add_ind = j; isupper = 0; min_val = min_cand; }
    }
  }
  int whole = w.dense;
  for (k = 0; k < LDP_N; k++) if (!isfinite(w.u[k])) whole = 1;
  /* M u for the general rows the search reads, before it (each sum as the single-row loop adds it, k ascending):
     the rows below the rate block share their columns [0, N), so four of them run side by side, one register
     each (four independent chains instead of one) */
  double mu[MA];
  int todo[MA], n_todo = 0;
  const double* u = w.u;
  for (int g = 0; g < MA; g++) {
    if (w.sense[LDP_N + g] & 5) continue;
    if (whole || g < N) {
      const double* Mg = w.M + NV * g;
      double sum = 0;
      if (whole) { for (k = 0; k < LDP_N; k++) sum += Mg[k] * u[k]; }
      else { for (k = row_lo(g); k < N; k++) sum += Mg[k] * u[k]; }   /* rate rows: no slack column */
      mu[g] = sum;
    } else todo[n_todo++] = g;
  }
  int t = 0;
  for (; t + 4 <= n_todo; t += 4) {
    const int g0 = todo[t], g1 = todo[t + 1], g2 = todo[t + 2], g3 = todo[t + 3];
    const double *a0 = w.M + NV * g0, *a1 = w.M + NV * g1, *a2 = w.M + NV * g2, *a3 = w.M + NV * g3;
    double s0 = 0, s1 = 0, s2 = 0, s3 = 0;
    for (k = 0; k < N; k++) {
      const double uk = u[k];
      s0 += a0[k] * uk; s1 += a1[k] * uk; s2 += a2[k] * uk; s3 += a3[k] * uk;
    }
    int c;
    if ((c = row_slack(g0)) >= 0) s0 += a0[c] * u[c];
    if ((c = row_slack(g1)) >= 0) s1 += a1[c] * u[c];
    if ((c = row_slack(g2)) >= 0) s2 += a2[c] * u[c];
    if ((c = row_slack(g3)) >= 0) s3 += a3[c] * u[c];
    mu[g0] = s0; mu[g1] = s1; mu[g2] = s2; mu[g3] = s3;
  }
  for (; t < n_todo; t++) {
    const int g = todo[t], c = row_slack(g);
    const double* Mg = w.M + NV * g;
    double sum = 0;
    for (k = 0; k < N; k++) sum += Mg[k] * u[k];
    if (c >= 0) sum += Mg[c] * u[c];
    mu[g] = sum;
  }
  for (j = LDP_N; j < LDP_M; j++) {
    if (w.sense[j] & 5) continue;
    Mu = mu[j - LDP_N];
    min_cand = w.dupper[j] - Mu;
    if (min_cand < min_val && min_cand < ep * w.scaling[j]) { add_ind = j; isupper = 1; min_val = min_cand; }
    else {
      min_cand = Mu - w.dlower[j];
      if (min_cand < min_val && min_cand < ep * w.scaling[j]) { add_ind = j; isupper = 0; min_val = min_cand; }
    }
  }
  if (add_ind == LDP_EMPTY) return 0;
  if (isupper) SET_UPPER(add_ind);
  else SET_LOWER(add_ind);
  double* swp = w.lam; w.lam = w.lam_star; w.lam_star = swp;
  ldp_add_constraint(add_ind, isupper ? 1 : -1);
  return 1;
}

static int remove_blocking(void) {
  int i, rm_ind = LDP_EMPTY;
  double alpha = 1e30, alpha_cand;
  const double dual_tol = w.s->dual_tol;
  for (i = 0; i < w.n_active; i++) {
    if (IS_IMMUTABLE(w.WS[i])) continue;
    if (IS_LOWER(w.WS[i])) { if (w.lam_star[i] < dual_tol) continue; }
    else if (w.lam_star[i] > -dual_tol) continue;
    if (w.sing_ind == LDP_EMPTY) alpha_cand = -w.lam[i] / (w.lam_star[i] - w.lam[i]);
    else alpha_cand = -w.lam[i] / w.lam_star[i];
    if (alpha_cand < alpha) { alpha = alpha_cand; rm_ind = i; }
  }
  if (rm_ind == LDP_EMPTY) return 0;
  if (w.sing_ind == LDP_EMPTY)
    for (i = 0; i < w.n_active; i++) w.lam[i] += alpha * (w.lam_star[i] - w.lam[i]);
  else
    for (i = 0; i < w.n_active; i++) w.lam[i] += alpha * w.lam_star[i];
  w.sing_ind = LDP_EMPTY;
  ldp_remove_constraint(rm_ind);
  return 1;
}

static void compute_CSP(void) {
  int i, j, disp, start_disp;
  double sum;
  /* the rows (forward) and columns (backward) of the p unit rows hold +0 among themselves: where every term is
     +0 times a finite value, a non-zero sum keeps its value and the terms are skipped */
  int fin = 1;
  for (j = 0; j < w.reuse_ind && j < w.p; j++) if (!isfinite(w.xldl[j])) fin = 0;
  for (i = w.reuse_ind, disp = ARSUM(w.reuse_ind); i < w.n_active; i++) {
    sum = IS_LOWER(w.WS[i]) ? -w.dlower[w.WS[i]] : -w.dupper[w.WS[i]];
    if (i < w.p && fin && sum != 0) disp += i;
    else for (j = 0; j < i; j++) sum -= w.L[disp++] * w.xldl[j];
    disp++;
    w.xldl[i] = sum;
    if (!isfinite(sum)) fin = 0;
  }
  for (i = w.reuse_ind; i < w.n_active; i++) w.zldl[i] = w.xldl[i] / w.D[i];
  start_disp = ARSUM(w.n_active) - 1;
  fin = 1;                                         /* lam_star[i + 1 .. p - 1] are finite */
  for (i = w.n_active - 1; i >= 0; i--) {
    sum = w.zldl[i];
    disp = start_disp--;
    const int stop = i < w.p ? w.p : i + 1;        /* rows j < stop of column i are unit rows: +0 */
    for (j = w.n_active - 1; j >= stop; j--) { sum -= w.lam_star[j] * w.L[disp]; disp -= j; }
    if (!(fin && sum != 0)) for (; j > i; j--) { sum -= w.lam_star[j] * w.L[disp]; disp -= j; }
    w.lam_star[i] = sum;
    if (i < w.p && !isfinite(sum)) fin = 0;
  }
  w.reuse_ind = w.n_active;
}

static void compute_singular_direction(void) {
  int i, j, disp, offset_L = ARSUM(w.sing_ind);
  int start_disp = offset_L - 1;
  for (i = w.sing_ind - 1; i >= 0; i--) {
    w.lam_star[i] = -w.L[offset_L + i];
    disp = start_disp--;
    for (j = w.sing_ind - 1; j > i; j--) { w.lam_star[i] -= w.lam_star[j] * w.L[disp]; disp -= j; }
  }
  w.lam_star[w.sing_ind] = 1;
  if (IS_LOWER(w.WS[w.sing_ind]))
    for (i = 0; i <= w.sing_ind; i++) w.lam_star[i] = -w.lam_star[i];
}

static int daqp_ldp(void) {
  int exitflag = -4, iter, tried_repair = 0, cycle_counter = 0;
  double best_fval = -1;
  for (iter = 1; iter < w.s->iter_limit; ++iter) {
    if (w.sing_ind == LDP_EMPTY) {
      compute_CSP();
      if (!remove_blocking()) {
        compute_primal_and_fval();
        if (w.fval > w.s->fval_bound) { exitflag = -1; break; }
        if (!add_infeasible()) { exitflag = (w.soft_slack > w.s->primal_tol) ? 2 : 1; break; }
        if (w.fval - best_fval < w.s->progress_tol) {
          if (cycle_counter++ > w.s->cycle_tol) {
            if (tried_repair == 1) { exitflag = -2; break; }
            tried_repair = 1;
            ldp_reset();
            for (int i = 0; i < LDP_M; i++) {      /* activate_constraints, its flag unused as in DAQP */
              if (IS_ACTIVE(i)) ldp_add_constraint(i, IS_LOWER(i) ? -1.0 : 1.0);
              if (w.sing_ind != LDP_EMPTY) { for (; i < LDP_M; i++) SET_INACTIVE(i); break; }
            }
            cycle_counter = 0;
            best_fval = -1;
          }
        } else { best_fval = w.fval; cycle_counter = 0; }
      }
    } else {
      compute_singular_direction();
      if (!remove_blocking()) { exitflag = -1; break; }
    }
  }
  w.iterations = iter;
  return exitflag;
}

/* daqp_quadprog(res, qp, settings) of DAQP v0.5.0 for H = f = NULL, n = ms = NV, m = MT, sense bits 0-7 */
static void nmpc_ldp_solve(daqp_result* res, const daqp_problem* qp, const daqp_settings* settings) {
  int i, j;
  w.s = settings;
  w.lam = w.lam_a; w.lam_star = w.lam_b;
  ldp_reset();
  for (i = 0; i < LDP_N; i++) w.scaling[i] = 1;
  for (i = 0; i < LDP_M; i++) w.sense[i] = qp->sense[i];
  /* update_M (copy A) and normalize_M in one pass per row */
  w.dense = !(settings->zero_tol > 0);            /* else a zero row would scale by 1/0: DAQP's NaN */
  double norms[MA];
  for (int g = 0; g < MA; g++) {
    const double* a = qp->A + NV * g;
    double s = 0;
    const int lo = row_lo(g), sl = row_slack(g);
    for (j = lo; j < N; j++) s += a[j] * a[j];
    if (sl >= 0) s += a[sl] * a[sl];
    norms[g] = s;
    if (!isfinite(s)) w.dense = 1;
  }
  if (w.dense) {                                   /* a non-finite entry: DAQP's dense loops */
    w.dirty = 1;
    for (int g = 0; g < MA; g++) {
      const double* a = qp->A + NV * g;
      double s = 0;
      for (j = 0; j < NV; j++) s += a[j] * a[j];
      norms[g] = s;
    }
  }
  else if (w.dirty) { memset(w.M, 0, sizeof w.M); w.dirty = 0; }
  for (int g = 0; g < MA; g++) {
    const double* a = qp->A + NV * g;
    double* m = w.M + NV * g;
    double s = norms[g];
    const int lo = w.dense ? 0 : row_lo(g), hi = w.dense ? NV : N, sl = w.dense ? -1 : row_slack(g);
    if (s < settings->zero_tol) {                  /* a zero row: ignored (IMMUTABLE), kept unscaled */
      w.sense[LDP_N + g] = 4;
      for (j = lo; j < hi; j++) m[j] = a[j];
      if (sl >= 0) m[sl] = a[sl];
      continue;
    }
    s = 1 / sqrt(s);
    w.scaling[LDP_N + g] = s;
    for (j = lo; j < hi; j++) m[j] = a[j] * s;
    if (sl >= 0) m[sl] = a[sl] * s;
  }
  for (i = 0; i < LDP_M; i++) {                    /* trivial infeasibility, unmarked equalities */
    if (IS_IMMUTABLE(i)) continue;
    const double diff = qp->bupper[i] - qp->blower[i];
    if (diff < -settings->primal_tol) { res->exitflag = -1; return; }
    else if (diff < settings->zero_tol) w.sense[i] |= 1 + 4;
  }
  for (i = 0; i < LDP_M; i++) {                    /* update_d (v = NULL) */
    w.dupper[i] = qp->bupper[i] * w.scaling[i];
    w.dlower[i] = qp->blower[i] * w.scaling[i];
  }
  w.reuse_ind = 0;
  for (i = 0; i < LDP_M; i++) {                    /* activate_constraints */
    if (IS_ACTIVE(i)) ldp_add_constraint(i, IS_LOWER(i) ? -1.0 : 1.0);
    if (w.sing_ind != LDP_EMPTY) {
      for (; i < LDP_M; i++) SET_INACTIVE(i);
      res->exitflag = -6;
      return;
    }
  }
  res->exitflag = daqp_ldp();
  if (res->exitflag > 0)                           /* ldp2qp_solution: x = u; λ* unscaled */
    for (i = 0; i < w.n_active; i++) w.lam_star[i] *= w.scaling[w.WS[i]];
  for (i = 0; i < LDP_N; i++) res->x[i] = w.u[i];
  if (res->lam != NULL) {
    for (i = 0; i < LDP_M; i++) res->lam[i] = 0;
    for (i = 0; i < w.n_active; i++) res->lam[w.WS[i]] = w.lam_star[i];
  }
  res->soft_slack = w.soft_slack;
  res->iter = w.iterations;
  res->nodes = 1;
}

void sharedenv_nmpc_ldp(daqp_result* res, const daqp_problem* qp, const daqp_settings* settings) {
  nmpc_ldp_solve(res, qp, settings);
}
"""
