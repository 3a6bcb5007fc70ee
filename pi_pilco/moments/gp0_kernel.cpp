// gp0 as compiled loops: the predictive moments of SE-kernel GPs at a Gaussian input and their
// analytic backward, the same maths and the same quantities as gp0_forward.py and
// gp0_backward.py, with no per-operation overhead. Loaded by pi_pilco/moments/gp0_compiled.py
// (torch.utils.cpp_extension). float64 on the CPU only.
//
// Shapes: n points, D inputs, E outputs, P = E(E+1)/2 pairs (diagonal pairs first), G = E + 2P
// quadratic forms (of the means, of the pairs' rows, of the pairs' columns), J = G + P matrices
// W_j (the G forms' K_g, then the pairs' cross terms C_ab), k = D + 2, mp = n rounded up to 4.
#include <torch/extension.h>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define GP0_AVX2 1
#endif

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

namespace {

constexpr double LOG_TINY = -700.0;  // as gp0_plan.LOG_TINY

using Vec = std::vector<double>;

// Index maps of the pairs, the G quadratic forms and the J matrices W_j (gp0_plan.py's Plan).
struct Layout {
  int64_t E, D, P, G, J, k;
  std::vector<int64_t> ia, ib, pair_of, a_of, t_of;
  Layout(int64_t E_, int64_t D_) : E(E_), D(D_) {
    for (int64_t a = 0; a < E; ++a) ia.push_back(a), ib.push_back(a);
    for (int64_t a = 0; a < E; ++a)
      for (int64_t b = a + 1; b < E; ++b) ia.push_back(a), ib.push_back(b);
    P = static_cast<int64_t>(ia.size());
    G = E + 2 * P;
    J = G + P;
    k = D + 2;
    pair_of.assign(E * E, 0);
    for (int64_t p = 0; p < P; ++p) pair_of[ia[p] * E + ib[p]] = pair_of[ib[p] * E + ia[p]] = p;
    // form j: its output a_of[j] and its T index t_of[j]; W_{G+p} uses T_{E+p}
    for (int64_t a = 0; a < E; ++a) a_of.push_back(a), t_of.push_back(a);
    for (int64_t p = 0; p < P; ++p) a_of.push_back(ia[p]), t_of.push_back(E + p);
    for (int64_t p = 0; p < P; ++p) a_of.push_back(ib[p]), t_of.push_back(E + p);
    for (int64_t p = 0; p < P; ++p) t_of.push_back(E + p);
  }
  // left and right factors of W_j: W_j = [j < G] diag(R) + (L R^T) * T_{t(j)}
  const double* left(const double* iLam, int64_t j, Vec& neg) const {
    if (j >= G) return iLam + ia[j - G] * D;
    const double* r = iLam + a_of[j] * D;
    for (int64_t d = 0; d < D; ++d) neg[d] = -r[d];
    return neg.data();
  }
  const double* right(const double* iLam, int64_t j) const {
    return iLam + (j >= G ? ib[j - G] : a_of[j]) * D;
  }
};

// ---- the pair products: rows of Q_p = exp(max(lhs_p rhs_p^T, LOG_TINY)), two at a time ----

#ifdef GP0_AVX2
// e^x for x in [LOG_TINY, 700]: x = k ln2 + r with |r| <= ln2 / 2, e^r by Taylor to r^12
// (truncation below 1e-17 relative), 2^k from the low mantissa bits of the rounding shifter
inline __m256d exp4(__m256d x) {
  const __m256d shifter = _mm256_set1_pd(6755399441055744.0);  // 1.5 * 2^52
  x = _mm256_max_pd(x, _mm256_set1_pd(LOG_TINY));
  __m256d t = _mm256_fmadd_pd(x, _mm256_set1_pd(1.4426950408889634074), shifter);
  __m256d kk = _mm256_sub_pd(t, shifter);
  __m256d r = _mm256_fnmadd_pd(kk, _mm256_set1_pd(0.693147180369123816490), x);
  r = _mm256_fnmadd_pd(kk, _mm256_set1_pd(1.90821492927058770002e-10), r);
  static const double coef[12] = {1.0 / 39916800.0, 1.0 / 3628800.0, 1.0 / 362880.0,
                                  1.0 / 40320.0,    1.0 / 5040.0,    1.0 / 720.0,
                                  1.0 / 120.0,      1.0 / 24.0,      1.0 / 6.0,
                                  0.5,              1.0,             1.0};
  __m256d p = _mm256_set1_pd(1.0 / 479001600.0);
  for (double c : coef) p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(c));
  __m256i bits = _mm256_add_epi64(_mm256_slli_epi64(_mm256_castpd_si256(t), 52),
                                  _mm256_set1_epi64x(int64_t(1023) << 52));
  return _mm256_mul_pd(p, _mm256_castsi256_pd(bits));
}

inline double hsum(__m256d v) {
  __m128d lo = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
  return _mm_cvtsd_f64(_mm_add_sd(lo, _mm_unpackhi_pd(lo, lo)));
}
#endif

// rows l0, l1 of Q against the k rows of RT (mp columns), times W's rows if given
inline void q_rows(const double* l0, const double* l1, const double* RT, int64_t k, int64_t mp,
                   const double* w0, const double* w1, double* q0, double* q1) {
#ifdef GP0_AVX2
  for (int64_t j = 0; j < mp; j += 4) {
    __m256d a0 = _mm256_setzero_pd(), a1 = a0;
    for (int64_t c = 0; c < k; ++c) {
      __m256d r = _mm256_loadu_pd(RT + c * mp + j);
      a0 = _mm256_fmadd_pd(_mm256_set1_pd(l0[c]), r, a0);
      a1 = _mm256_fmadd_pd(_mm256_set1_pd(l1[c]), r, a1);
    }
    a0 = exp4(a0);
    a1 = exp4(a1);
    if (w0 != nullptr) {
      a0 = _mm256_mul_pd(a0, _mm256_loadu_pd(w0 + j));
      a1 = _mm256_mul_pd(a1, _mm256_loadu_pd(w1 + j));
    }
    _mm256_storeu_pd(q0 + j, a0);
    _mm256_storeu_pd(q1 + j, a1);
  }
#else
  for (int64_t j = 0; j < mp; ++j) {
    double a0 = 0.0, a1 = 0.0;
    for (int64_t c = 0; c < k; ++c) a0 += l0[c] * RT[c * mp + j], a1 += l1[c] * RT[c * mp + j];
    q0[j] = std::exp(std::max(a0, LOG_TINY)) * (w0 != nullptr ? w0[j] : 1.0);
    q1[j] = std::exp(std::max(a1, LOG_TINY)) * (w1 != nullptr ? w1[j] : 1.0);
  }
#endif
}

// y0[c] = q0 . XT[c] and y1[c] = q1 . XT[c] for the cols rows of XT (zero padded to mp)
inline void row_dots(const double* q0, const double* q1, const double* XT, int64_t cols,
                     int64_t mp, double* y0, double* y1) {
#ifdef GP0_AVX2
  int64_t c = 0;
  for (; c + 4 <= cols; c += 4) {
    __m256d s[8];
    for (auto& v : s) v = _mm256_setzero_pd();
    const double* X0 = XT + c * mp;
    for (int64_t j = 0; j < mp; j += 4) {
      __m256d a = _mm256_loadu_pd(q0 + j), b = _mm256_loadu_pd(q1 + j);
      for (int64_t d = 0; d < 4; ++d) {
        __m256d x = _mm256_loadu_pd(X0 + d * mp + j);
        s[d] = _mm256_fmadd_pd(a, x, s[d]);
        s[4 + d] = _mm256_fmadd_pd(b, x, s[4 + d]);
      }
    }
    for (int64_t d = 0; d < 4; ++d) y0[c + d] = hsum(s[d]), y1[c + d] = hsum(s[4 + d]);
  }
  for (; c < cols; ++c) {
    __m256d s0 = _mm256_setzero_pd(), s1 = s0;
    for (int64_t j = 0; j < mp; j += 4) {
      __m256d x = _mm256_loadu_pd(XT + c * mp + j);
      s0 = _mm256_fmadd_pd(_mm256_loadu_pd(q0 + j), x, s0);
      s1 = _mm256_fmadd_pd(_mm256_loadu_pd(q1 + j), x, s1);
    }
    y0[c] = hsum(s0), y1[c] = hsum(s1);
  }
#else
  for (int64_t c = 0; c < cols; ++c) {
    double s0 = 0.0, s1 = 0.0;
    for (int64_t j = 0; j < mp; ++j) s0 += q0[j] * XT[c * mp + j], s1 += q1[j] * XT[c * mp + j];
    y0[c] = s0, y1[c] = s1;
  }
#endif
}

// Y2T[c] += x0[c] q0 + x1[c] q1
inline void rank2(const double* q0, const double* q1, const double* x0, const double* x1,
                  int64_t cols, int64_t mp, double* Y2T) {
  for (int64_t c = 0; c < cols; ++c) {
    double* y = Y2T + c * mp;
#ifdef GP0_AVX2
    __m256d a = _mm256_set1_pd(x0[c]), b = _mm256_set1_pd(x1[c]);
    for (int64_t j = 0; j < mp; j += 4) {
      __m256d v = _mm256_fmadd_pd(a, _mm256_loadu_pd(q0 + j), _mm256_loadu_pd(y + j));
      _mm256_storeu_pd(y + j, _mm256_fmadd_pd(b, _mm256_loadu_pd(q1 + j), v));
    }
#else
    for (int64_t j = 0; j < mp; ++j) y[j] += x0[c] * q0[j] + x1[c] * q1[j];
#endif
  }
}

// For each pair, the rows of Q_p made two at a time and used at once, so Q is never stored:
//   diagonal pairs a < E:  Yd_a = (Q_a * W_a) Xd_a   (W_a = beta_a beta_a^T - iK_a, if given)
//   off-diagonal pairs:    Y1_p = Q_p Xr_p,  Y2_p = Q_p^T Xl_p
// lhs (P, n, k), rhsT (P, k, mp), W (E, n, mp) or null, XdT (E, cd, mp), XrT (P - E, k, mp),
// Xl (P - E, n, k); out Yd (E, n, cd), Y1 (P - E, n, k), Y2T (P - E, k, mp), zeroed.
void pair_products(const double* lhs, const double* rhsT, const double* W, const double* XdT,
                   const double* XrT, const double* Xl, int64_t E, int64_t P, int64_t n,
                   int64_t k, int64_t mp, int64_t cd, double* Yd, double* Y1, double* Y2T) {
  const int64_t cmax = std::max(cd, k);
  Vec buf(2 * mp + 2 * cmax);
  double *q0 = buf.data(), *q1 = q0 + mp, *spare = q1 + mp;
  for (int64_t p = 0; p < P; ++p) {
    const double* RT = rhsT + p * k * mp;
    for (int64_t i = 0; i < n; i += 2) {
      const bool two = i + 1 < n;
      const double* l0 = lhs + (p * n + i) * k;
      const double* l1 = two ? l0 + k : l0;
      if (p < E) {
        const double* w0 = W != nullptr ? W + (p * n + i) * mp : nullptr;
        const double* w1 = W != nullptr && two ? w0 + mp : w0;
        q_rows(l0, l1, RT, k, mp, w0, w1, q0, q1);
        double* y = Yd + (p * n + i) * cd;
        row_dots(q0, q1, XdT + p * cd * mp, cd, mp, y, two ? y + cd : spare);
      } else {
        const int64_t o = p - E;
        q_rows(l0, l1, RT, k, mp, nullptr, nullptr, q0, q1);
        if (!two) std::fill(q1, q1 + mp, 0.0);
        double* y = Y1 + (o * n + i) * k;
        row_dots(q0, q1, XrT + o * k * mp, k, mp, y, two ? y + k : spare);
        const double* x0 = Xl + (o * n + i) * k;
        rank2(q0, q1, x0, two ? x0 + k : x0, k, mp, Y2T + o * k * mp);
      }
    }
  }
}

// ---- small dense algebra ----

// T = (S^-1 + diag(s2))^-1 = S - S s (I + s S s)^-1 s S (s = sqrt(s2)) and log|I + s S s| / 2,
// by a Cholesky factor L of I + s S s: T = S - Wt^T Wt with Wt = L^-1 s S
double woodbury(const double* S, const double* s2, int64_t D, double* T) {
  Vec sc(D), sS(D * D), L(D * D, 0.0);
  for (int64_t d = 0; d < D; ++d) sc[d] = std::sqrt(s2[d]);
  for (int64_t d = 0; d < D; ++d)
    for (int64_t e = 0; e < D; ++e) sS[d * D + e] = sc[d] * S[d * D + e];
  double hld = 0.0;
  for (int64_t j = 0; j < D; ++j) {
    for (int64_t i = j; i < D; ++i) {
      double v = sS[i * D + j] * sc[j] + (i == j ? 1.0 : 0.0);
      for (int64_t c = 0; c < j; ++c) v -= L[i * D + c] * L[j * D + c];
      if (i == j) {
        L[j * D + j] = std::sqrt(v);
        hld += std::log(L[j * D + j]);
      } else {
        L[i * D + j] = v / L[j * D + j];
      }
    }
  }
  Vec Wt(D * D);  // forward substitution, column by column
  for (int64_t e = 0; e < D; ++e)
    for (int64_t i = 0; i < D; ++i) {
      double v = sS[i * D + e];
      for (int64_t c = 0; c < i; ++c) v -= L[i * D + c] * Wt[c * D + e];
      Wt[i * D + e] = v / L[i * D + i];
    }
  for (int64_t d = 0; d < D; ++d)
    for (int64_t e = 0; e < D; ++e) {
      double v = 0.0;
      for (int64_t c = 0; c < D; ++c) v += Wt[c * D + d] * Wt[c * D + e];
      T[d * D + e] = S[d * D + e] - v;
    }
  return hld;
}

inline double quad(const double* x, const double* A, int64_t D) {
  double s = 0.0;
  for (int64_t d = 0; d < D; ++d) {
    double r = 0.0;
    for (int64_t e = 0; e < D; ++e) r += A[d * D + e] * x[e];
    s += x[d] * r;
  }
  return s;
}

void check(const torch::Tensor& t, const char* name, int64_t dim) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == torch::kDouble,
              "gp0 kernel: ", name, " must be a float64 CPU tensor");
  TORCH_CHECK(t.dim() == dim, "gp0 kernel: ", name, " must have ", dim, " dimensions");
}

}  // namespace

// Forward: (M, V, C) and what the backward needs:
//   [M (E), V (E, E), C (D, E), nu (n, D), T (E+P, D, D), s2 (E+P, D), Wm (J, D, D), q (E, n),
//    bq (E, n), u (E, D), Gl (P, n, k), Gr (P, n, k), Qbb (P, n), Qtba (P, n)]
// Bp: beta_a beta_a^T - iK_a padded to (E, n, mp), or an empty tensor (RBF network). Qbb and
// Qtba (Q_p beta_b and Q_p^T beta_a, for the gradient of beta) only with need_beta and no Bp.
std::vector<torch::Tensor> forward(torch::Tensor m, torch::Tensor S, torch::Tensor X,
                                   torch::Tensor beta, torch::Tensor ell, torch::Tensor sf2,
                                   torch::Tensor Bp, bool need_beta) {
  check(m, "m", 1), check(S, "S", 2), check(X, "X", 2), check(beta, "beta", 2);
  check(ell, "ell", 2), check(sf2, "sf2", 1);
  m = m.contiguous(), S = S.contiguous(), X = X.contiguous(), beta = beta.contiguous();
  ell = ell.contiguous(), sf2 = sf2.contiguous();
  const int64_t D = m.size(0), n = X.size(0), E = ell.size(0);
  TORCH_CHECK(S.size(0) == D && S.size(1) == D && X.size(1) == D && ell.size(1) == D,
              "gp0 kernel: m (D,), S (D, D), X (n, D) and the lengthscales (E, D) disagree on D");
  TORCH_CHECK(beta.size(0) == E && beta.size(1) == n && sf2.size(0) == E,
              "gp0 kernel: beta must be (E, n) and the signal variances (E,)");
  const Layout lay(E, D);
  const int64_t P = lay.P, G = lay.G, J = lay.J, k = lay.k, mp = (n + 3) / 4 * 4;
  const bool has_b = Bp.numel() > 0;
  if (has_b) {
    check(Bp, "B", 3);
    TORCH_CHECK(Bp.is_contiguous() && Bp.size(0) == E && Bp.size(1) == n && Bp.size(2) == mp,
                "gp0 kernel: B must be contiguous of shape (E, n, n rounded up to 4)");
  }
  need_beta = need_beta && !has_b;
  auto opt = m.options();
  auto M = torch::empty({E}, opt), V = torch::empty({E, E}, opt), C = torch::empty({D, E}, opt);
  auto nu_t = torch::empty({n, D}, opt), T_t = torch::empty({E + P, D, D}, opt);
  auto s2_t = torch::empty({E + P, D}, opt), Wm_t = torch::empty({J, D, D}, opt);
  auto q_t = torch::empty({E, n}, opt), bq_t = torch::empty({E, n}, opt);
  auto u_t = torch::zeros({E, D}, opt);
  auto Gl_t = torch::empty({P, n, k}, opt), Gr_t = torch::empty({P, n, k}, opt);
  auto Qbb_t = torch::empty({need_beta ? P : 0, n}, opt);
  auto Qtba_t = torch::empty({need_beta ? P : 0, n}, opt);
  const double *pm = m.data_ptr<double>(), *pS = S.data_ptr<double>();
  const double *pX = X.data_ptr<double>(), *pb = beta.data_ptr<double>();
  const double *pell = ell.data_ptr<double>(), *psf2 = sf2.data_ptr<double>();
  double *nu = nu_t.data_ptr<double>(), *T = T_t.data_ptr<double>(), *s2 = s2_t.data_ptr<double>();
  double *Wm = Wm_t.data_ptr<double>(), *q = q_t.data_ptr<double>(), *bq = bq_t.data_ptr<double>();
  double *u = u_t.data_ptr<double>(), *Gl = Gl_t.data_ptr<double>(), *Gr = Gr_t.data_ptr<double>();

  Vec iLam(E * D);
  for (int64_t i = 0; i < E * D; ++i) iLam[i] = 1.0 / (pell[i] * pell[i]);
  for (int64_t i = 0; i < n; ++i)
    for (int64_t d = 0; d < D; ++d) nu[i * D + d] = pX[i * D + d] - pm[d];
  // every determinant and inverse needed is of I + s S s: s^2 = Lambda_a^-1 for the means,
  // Lambda_a^-1 + Lambda_b^-1 for the pairs
  Vec hld(E + P);
  for (int64_t g = 0; g < E + P; ++g) {
    for (int64_t d = 0; d < D; ++d)
      s2[g * D + d] = g < E ? iLam[g * D + d]
                            : iLam[lay.ia[g - E] * D + d] + iLam[lay.ib[g - E] * D + d];
    hld[g] = woodbury(pS, s2 + g * D, D, T + g * D * D);
  }
  Vec neg(D);
  for (int64_t j = 0; j < J; ++j) {
    const double *Lw = lay.left(iLam.data(), j, neg), *Rw = lay.right(iLam.data(), j);
    const double* Tj = T + lay.t_of[j] * D * D;
    double* Wj = Wm + j * D * D;
    for (int64_t d = 0; d < D; ++d)
      for (int64_t e = 0; e < D; ++e)
        Wj[d * D + e] = Lw[d] * Tj[d * D + e] * Rw[e] + (j < G && d == e ? Rw[d] : 0.0);
  }
  // the exponents: e_j(i) = c_j - nu_i^T W_j nu_i / 2 for the G quadratic forms
  Vec ex(G * n);
  for (int64_t j = 0; j < G; ++j) {
    const double c = std::log(psf2[lay.a_of[j]]) - (j < E + P ? hld[j] : 0.0);
    for (int64_t i = 0; i < n; ++i) ex[j * n + i] = c - 0.5 * quad(nu + i * D, Wm + j * D * D, D);
  }
  // mean and S^-1 Cov[x, f] = K_a sum_i bq_ai nu_i
  double* pM = M.data_ptr<double>();
  for (int64_t a = 0; a < E; ++a) {
    double s = 0.0;
    for (int64_t i = 0; i < n; ++i) {
      q[a * n + i] = std::exp(std::max(ex[a * n + i], LOG_TINY));
      bq[a * n + i] = pb[a * n + i] * q[a * n + i];
      s += bq[a * n + i];
      for (int64_t d = 0; d < D; ++d) u[a * D + d] += bq[a * n + i] * nu[i * D + d];
    }
    pM[a] = s;
    for (int64_t d = 0; d < D; ++d) {
      double v = 0.0;
      for (int64_t e = 0; e < D; ++e) v += Wm[(a * D + d) * D + e] * u[a * D + e];
      C.data_ptr<double>()[d * E + a] = v;
    }
  }
  // Q_p = exp(lhs rhs^T) with lhs = [nu C_p, e_a, 1] and rhs = [nu, 1, e_b]
  Vec lhs(P * n * k), rhsT(P * k * mp, 0.0);
  for (int64_t p = 0; p < P; ++p) {
    const double* Wc = Wm + (G + p) * D * D;
    for (int64_t i = 0; i < n; ++i) {
      double* l = lhs.data() + (p * n + i) * k;
      for (int64_t e = 0; e < D; ++e) {
        double v = 0.0;
        for (int64_t d = 0; d < D; ++d) v += nu[i * D + d] * Wc[d * D + e];
        l[e] = v;
      }
      l[D] = ex[(E + p) * n + i];
      l[D + 1] = 1.0;
      double* r = rhsT.data() + p * k * mp;
      for (int64_t d = 0; d < D; ++d) r[d * mp + i] = nu[i * D + d];
      r[D * mp + i] = 1.0;
      r[(D + 1) * mp + i] = ex[(E + P + p) * n + i];
    }
  }
  // right factors: diagonal pairs [rhs, lhs] (times beta_a without B: W = Q * beta_a beta_a^T),
  // off-diagonal pairs bb * rhs and ba * lhs
  const int64_t cd = 2 * k, O = P - E;
  Vec XdT(E * cd * mp, 0.0), XrT(O * k * mp, 0.0), Xl(O * n * k);
  for (int64_t a = 0; a < E; ++a)
    for (int64_t i = 0; i < n; ++i) {
      const double w = has_b ? 1.0 : pb[a * n + i];
      for (int64_t c = 0; c < k; ++c) {
        XdT[(a * cd + c) * mp + i] = w * rhsT[(a * k + c) * mp + i];
        XdT[(a * cd + k + c) * mp + i] = w * lhs[(a * n + i) * k + c];
      }
    }
  for (int64_t o = 0; o < O; ++o) {
    const int64_t p = E + o;
    const double *ba = pb + lay.ia[p] * n, *bb = pb + lay.ib[p] * n;
    for (int64_t i = 0; i < n; ++i)
      for (int64_t c = 0; c < k; ++c) {
        XrT[(o * k + c) * mp + i] = bb[i] * rhsT[(p * k + c) * mp + i];
        Xl[(o * n + i) * k + c] = ba[i] * lhs[(p * n + i) * k + c];
      }
  }
  Vec Yd(E * n * cd), Y1(O * n * k), Y2T(O * k * mp, 0.0);
  pair_products(lhs.data(), rhsT.data(), has_b ? Bp.data_ptr<double>() : nullptr, XdT.data(),
                XrT.data(), Xl.data(), E, P, n, k, mp, cd, Yd.data(), Y1.data(), Y2T.data());
  // dEff_p / dlhs_p and dEff_p / drhs_p, and E[f_a f_b] = 1^T W_p 1 (rhs column D is ones)
  Vec Eff(P, 0.0);
  double *Qbb = need_beta ? Qbb_t.data_ptr<double>() : nullptr;
  double *Qtba = need_beta ? Qtba_t.data_ptr<double>() : nullptr;
  for (int64_t p = 0; p < P; ++p) {
    const double *ba = pb + lay.ia[p] * n, *bb = pb + lay.ib[p] * n;
    for (int64_t i = 0; i < n; ++i) {
      double *gl = Gl + (p * n + i) * k, *gr = Gr + (p * n + i) * k;
      if (p < E) {
        const double* y = Yd.data() + (p * n + i) * cd;
        const double w = has_b ? 1.0 : ba[i];
        for (int64_t c = 0; c < k; ++c) gl[c] = w * y[c], gr[c] = w * y[k + c];
        if (need_beta) Qbb[p * n + i] = Qtba[p * n + i] = y[D];
      } else {
        const int64_t o = p - E;
        const double* y = Y1.data() + (o * n + i) * k;
        for (int64_t c = 0; c < k; ++c) {
          gl[c] = ba[i] * y[c];
          gr[c] = bb[i] * Y2T[(o * k + c) * mp + i];
        }
        if (need_beta) Qbb[p * n + i] = y[D], Qtba[p * n + i] = Y2T[(o * k + D + 1) * mp + i];
      }
      Eff[p] += gl[D];
    }
    if (p < E && has_b) Eff[p] += psf2[p];
  }
  double* pV = V.data_ptr<double>();
  for (int64_t a = 0; a < E; ++a)
    for (int64_t b = 0; b < E; ++b) pV[a * E + b] = Eff[lay.pair_of[a * E + b]] - pM[a] * pM[b];
  return {M, V, C, nu_t, T_t, s2_t, Wm_t, q_t, bq_t, u_t, Gl_t, Gr_t, Qbb_t, Qtba_t};
}

// Backward: the vector-Jacobian product of forward for (m, S, X, beta, ell, sf2), from what
// forward returned (`saved` = its outputs 3 to 13 and M); empty tensors where need is false.
std::vector<torch::Tensor> backward(std::vector<torch::Tensor> saved, torch::Tensor M_t,
                                    torch::Tensor ell, torch::Tensor sf2, bool has_b,
                                    torch::Tensor gM_t, torch::Tensor gV_t, torch::Tensor gC_t,
                                    std::vector<bool> need) {
  TORCH_CHECK(saved.size() == 11 && need.size() == 6, "gp0 kernel: backward's arguments");
  auto nu_t = saved[0], T_t = saved[1], s2_t = saved[2], Wm_t = saved[3], q_t = saved[4];
  auto bq_t = saved[5], u_t = saved[6], Gl_t = saved[7], Gr_t = saved[8];
  auto Qbb_t = saved[9], Qtba_t = saved[10];
  gM_t = gM_t.contiguous(), gV_t = gV_t.contiguous(), gC_t = gC_t.contiguous();
  ell = ell.contiguous(), sf2 = sf2.contiguous();
  const int64_t n = nu_t.size(0), D = nu_t.size(1), E = ell.size(0);
  const Layout lay(E, D);
  const int64_t P = lay.P, G = lay.G, J = lay.J, k = lay.k;
  const double *nu = nu_t.data_ptr<double>(), *T = T_t.data_ptr<double>();
  const double *s2 = s2_t.data_ptr<double>(), *Wm = Wm_t.data_ptr<double>();
  const double *q = q_t.data_ptr<double>(), *bq = bq_t.data_ptr<double>();
  const double *u = u_t.data_ptr<double>(), *Gl = Gl_t.data_ptr<double>();
  const double *Gr = Gr_t.data_ptr<double>(), *pM = M_t.data_ptr<double>();
  const double *gM = gM_t.data_ptr<double>(), *gV = gV_t.data_ptr<double>();
  const double *gC = gC_t.data_ptr<double>(), *pell = ell.data_ptr<double>();
  const double* psf2 = sf2.data_ptr<double>();
  Vec iLam(E * D);
  for (int64_t i = 0; i < E * D; ++i) iLam[i] = 1.0 / (pell[i] * pell[i]);

  // V = Eff[pair_of] - M M^T
  Vec gEff(P, 0.0), gMt(E);
  for (int64_t a = 0; a < E; ++a)
    for (int64_t b = 0; b < E; ++b) gEff[lay.pair_of[a * E + b]] += gV[a * E + b];
  for (int64_t a = 0; a < E; ++a) {
    double s = 0.0;
    for (int64_t b = 0; b < E; ++b) s += (gV[a * E + b] + gV[b * E + a]) * pM[b];
    gMt[a] = gM[a] - s;
  }
  // C_a = K_a u_a with u = bq @ nu and M = sum bq
  Vec gu(E * D, 0.0), gbq(E * n);
  for (int64_t a = 0; a < E; ++a)
    for (int64_t e = 0; e < D; ++e)
      for (int64_t d = 0; d < D; ++d) gu[a * D + e] += Wm[(a * D + d) * D + e] * gC[d * E + a];
  for (int64_t a = 0; a < E; ++a)
    for (int64_t i = 0; i < n; ++i) {
      double v = gMt[a];
      for (int64_t e = 0; e < D; ++e) v += gu[a * D + e] * nu[i * D + e];
      gbq[a * n + i] = v;
    }
  // the exponents e_j of the means, the rows (lhs column D) and the columns (rhs column D + 1)
  Vec ge(G * n), gesum(G, 0.0);
  for (int64_t i = 0; i < n; ++i) {
    for (int64_t a = 0; a < E; ++a) ge[a * n + i] = gbq[a * n + i] * bq[a * n + i];
    for (int64_t p = 0; p < P; ++p) {
      ge[(E + p) * n + i] = gEff[p] * Gl[(p * n + i) * k + D];
      ge[(E + P + p) * n + i] = gEff[p] * Gr[(p * n + i) * k + D + 1];
    }
  }
  for (int64_t j = 0; j < G; ++j)
    for (int64_t i = 0; i < n; ++i) gesum[j] += ge[j * n + i];
  // e_j(i) = c_j - nu_i^T W_j nu_i / 2 (W_j symmetric), lhs = nu C_p, rhs = nu
  Vec gnu(n * D, 0.0), gW(J * D * D, 0.0), gN(D * D);
  for (int64_t i = 0; i < n; ++i) {
    const double* x = nu + i * D;
    std::fill(gN.begin(), gN.end(), 0.0);
    for (int64_t j = 0; j < G; ++j) {
      const double g = -0.5 * ge[j * n + i];
      const double* Wj = Wm + j * D * D;
      double* gWj = gW.data() + j * D * D;
      for (int64_t d = 0; d < D; ++d)
        for (int64_t e = 0; e < D; ++e) {
          gN[d * D + e] += g * Wj[d * D + e];
          gWj[d * D + e] += g * x[d] * x[e];
        }
    }
    double* gx = gnu.data() + i * D;
    for (int64_t d = 0; d < D; ++d) {
      double v = 0.0;
      for (int64_t e = 0; e < D; ++e) v += gN[d * D + e] * x[e];
      gx[d] = 2.0 * v;
      for (int64_t a = 0; a < E; ++a) gx[d] += bq[a * n + i] * gu[a * D + d];
    }
    for (int64_t p = 0; p < P; ++p) {
      const double* gl = Gl + (p * n + i) * k;
      const double* gr = Gr + (p * n + i) * k;
      const double* Wc = Wm + (G + p) * D * D;
      double* gWc = gW.data() + (G + p) * D * D;
      for (int64_t d = 0; d < D; ++d) {
        double v = gr[d];
        for (int64_t e = 0; e < D; ++e) {
          v += gl[e] * Wc[d * D + e];
          gWc[d * D + e] += x[d] * gEff[p] * gl[e];
        }
        gx[d] += gEff[p] * v;
      }
    }
  }
  for (int64_t a = 0; a < E; ++a)
    for (int64_t d = 0; d < D; ++d)
      for (int64_t e = 0; e < D; ++e) gW[(a * D + d) * D + e] += gC[d * E + a] * u[a * D + e];
  // c_j = log sf2_{a(j)} - [j < E + P] half_logdet_j
  Vec gcsf(E, 0.0), ghld(E + P);
  for (int64_t j = 0; j < G; ++j) gcsf[lay.a_of[j]] += gesum[j];
  for (int64_t g = 0; g < E + P; ++g) ghld[g] = -gesum[g];
  // W_j = [j < G] diag(R_j) + (L_j R_j^T) * T_{t(j)}
  Vec gT((E + P) * D * D, 0.0), neg(D);
  for (int64_t j = 0; j < J; ++j) {
    const double *Lw = lay.left(iLam.data(), j, neg), *Rw = lay.right(iLam.data(), j);
    double* gTj = gT.data() + lay.t_of[j] * D * D;
    for (int64_t d = 0; d < D; ++d)
      for (int64_t e = 0; e < D; ++e) gTj[d * D + e] += Lw[d] * gW[(j * D + d) * D + e] * Rw[e];
  }
  auto opt = nu_t.options();
  torch::Tensor gm_t = torch::empty({0}, opt), gS_t = gm_t, gX_t = gm_t, gbeta_t = gm_t;
  torch::Tensor gell_t = gm_t, gsf2_t = gm_t;
  if (need[1]) {
    // T = (S^-1 + s2)^-1: dT = Z dS Z^T - T d(s2) T with Z = I - T s2, and half_logdet =
    // log|I + S s2| / 2: gS = sum_g (Z^T gT + ghld s2 / 2) Z, symmetrised
    gS_t = torch::zeros({D, D}, opt);
    double* gS = gS_t.data_ptr<double>();
    Vec Z(D * D), K(D * D);
    for (int64_t g = 0; g < E + P; ++g) {
      const double *Tg = T + g * D * D, *sg = s2 + g * D, *gTg = gT.data() + g * D * D;
      for (int64_t d = 0; d < D; ++d)
        for (int64_t e = 0; e < D; ++e) Z[d * D + e] = (d == e ? 1.0 : 0.0) - Tg[d * D + e] * sg[e];
      for (int64_t d = 0; d < D; ++d)
        for (int64_t e = 0; e < D; ++e) {
          double v = d == e ? 0.5 * ghld[g] * sg[d] : 0.0;
          for (int64_t c = 0; c < D; ++c) v += Z[c * D + d] * gTg[c * D + e];
          K[d * D + e] = v;
        }
      for (int64_t d = 0; d < D; ++d)
        for (int64_t e = 0; e < D; ++e) {
          double v = 0.0;
          for (int64_t c = 0; c < D; ++c) v += K[d * D + c] * Z[c * D + e];
          gS[d * D + e] += v;
        }
    }
    for (int64_t d = 0; d < D; ++d)
      for (int64_t e = 0; e < d; ++e)
        gS[d * D + e] = gS[e * D + d] = 0.5 * (gS[d * D + e] + gS[e * D + d]);
  }
  if (need[0]) {
    gm_t = torch::zeros({D}, opt);
    double* gm = gm_t.data_ptr<double>();
    for (int64_t i = 0; i < n; ++i)
      for (int64_t d = 0; d < D; ++d) gm[d] -= gnu[i * D + d];
  }
  if (need[2]) gX_t = torch::from_blob(gnu.data(), {n, D}, opt).clone();
  if (need[3]) {
    TORCH_CHECK(!has_b && Qbb_t.numel() == P * n, "gp0 kernel: beta's gradient needs no B");
    gbeta_t = torch::empty({E, n}, opt);
    double* gb = gbeta_t.data_ptr<double>();
    const double *Qbb = Qbb_t.data_ptr<double>(), *Qtba = Qtba_t.data_ptr<double>();
    for (int64_t a = 0; a < E; ++a)
      for (int64_t i = 0; i < n; ++i) gb[a * n + i] = gbq[a * n + i] * q[a * n + i];
    for (int64_t p = 0; p < P; ++p)
      for (int64_t i = 0; i < n; ++i) {
        gb[lay.ia[p] * n + i] += gEff[p] * Qbb[p * n + i];
        gb[lay.ib[p] * n + i] += gEff[p] * Qtba[p * n + i];
      }
  }
  if (need[4]) {
    // through T (T d(s2) T), half_logdet and the factors L_j, R_j of the W_j
    Vec giLam(E * D, 0.0), TgT(D * D);
    auto add = [&](int64_t a, int64_t d, double v) { giLam[a * D + d] += v; };
    for (int64_t g = 0; g < E + P; ++g) {
      const double *Tg = T + g * D * D, *gTg = gT.data() + g * D * D;
      for (int64_t d = 0; d < D; ++d)
        for (int64_t e = 0; e < D; ++e) {
          double v = 0.0;
          for (int64_t c = 0; c < D; ++c) v += Tg[d * D + c] * gTg[c * D + e];
          TgT[d * D + e] = v;
        }
      for (int64_t d = 0; d < D; ++d) {
        double v = 0.5 * ghld[g] * Tg[d * D + d];
        for (int64_t e = 0; e < D; ++e) v -= TgT[d * D + e] * Tg[d * D + e];
        if (g < E) {
          add(g, d, v);
        } else {
          add(lay.ia[g - E], d, v), add(lay.ib[g - E], d, v);
        }
      }
    }
    for (int64_t j = 0; j < J; ++j) {
      const double *Lw = lay.left(iLam.data(), j, neg), *Rw = lay.right(iLam.data(), j);
      const double* Tj = T + lay.t_of[j] * D * D;
      const double* gWj = gW.data() + j * D * D;
      const int64_t la = j < G ? lay.a_of[j] : lay.ia[j - G];
      const int64_t ra = j < G ? lay.a_of[j] : lay.ib[j - G];
      const double lsign = j < G ? -1.0 : 1.0;  // L_j = -iLam_a for the K_g
      for (int64_t d = 0; d < D; ++d) {
        double gl = 0.0, gr = j < G ? gWj[d * D + d] : 0.0;
        for (int64_t e = 0; e < D; ++e) {
          gl += gWj[d * D + e] * Tj[d * D + e] * Rw[e];
          gr += gWj[e * D + d] * Tj[e * D + d] * Lw[e];
        }
        add(la, d, lsign * gl);
        add(ra, d, gr);
      }
    }
    gell_t = torch::empty({E, D}, opt);
    double* gell = gell_t.data_ptr<double>();
    for (int64_t i = 0; i < E * D; ++i) gell[i] = -2.0 * giLam[i] / (pell[i] * pell[i] * pell[i]);
  }
  if (need[5]) {
    gsf2_t = torch::empty({E}, opt);
    double* gs = gsf2_t.data_ptr<double>();
    for (int64_t a = 0; a < E; ++a) gs[a] = gcsf[a] / psf2[a] + (has_b ? gEff[a] : 0.0);
  }
  return {gm_t, gS_t, gX_t, gbeta_t, gell_t, gsf2_t};
}

bool vectorised() {
#ifdef GP0_AVX2
  return true;
#else
  return false;
#endif
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, mod) {
  mod.def("forward", &forward, "gp0's moments and what its backward needs");
  mod.def("backward", &backward, "gp0's vector-Jacobian product");
  mod.def("vectorised", &vectorised, "whether the pair products use AVX2 and FMA");
}
