// A probe, not part of the package: gp0's pair products in one pass of hand-vectorised AVX2
// code, for benchmarks/experiments/fused_pair_kernel.py. For each pair p the rows of
// Q_p = exp(lhs_p rhs_p^T) are made two at a time in L1 and used at once:
//   diagonal pairs a < E:  Yd_a = (Q_a * W_a) Xd_a
//   off-diagonal pairs:    Y1_p = Q_p Xr_p,  Y2_p = Q_p^T Xl_p
// so Q is never written to memory. Also the primitives the probe times: exp alone, and a
// tiny elementwise product as an ATen call from C++ and as a raw loop.
#include <immintrin.h>
#include <torch/extension.h>

#include <algorithm>
#include <cstdint>
#include <vector>

namespace {

constexpr double LOG_TINY = -700.0;  // as gp0_plan.LOG_TINY

// e^x for x in [LOG_TINY, 700]: x = k ln2 + r with |r| <= ln2 / 2, e^r by Taylor to r^12
// (truncation below 1e-17 relative), 2^k from the low mantissa bits of the rounding shifter
inline __m256d exp4(__m256d x) {
  const __m256d shifter = _mm256_set1_pd(6755399441055744.0);  // 1.5 * 2^52
  x = _mm256_max_pd(x, _mm256_set1_pd(LOG_TINY));
  __m256d t = _mm256_fmadd_pd(x, _mm256_set1_pd(1.4426950408889634074), shifter);
  __m256d k = _mm256_sub_pd(t, shifter);
  __m256d r = _mm256_fnmadd_pd(k, _mm256_set1_pd(0.693147180369123816490), x);
  r = _mm256_fnmadd_pd(k, _mm256_set1_pd(1.90821492927058770002e-10), r);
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

// rows l0, l1 of Q against the k rows of RT (mp columns, a multiple of 4), times W's rows
inline void q_rows(const double* l0, const double* l1, const double* RT, int64_t k, int64_t mp,
                   const double* w0, const double* w1, double* q0, double* q1) {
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
}

// y0[c] = q0 . XT[c] and y1[c] = q1 . XT[c] for the cols rows of XT (zero padded to mp)
inline void row_dots(const double* q0, const double* q1, const double* XT, int64_t cols,
                     int64_t mp, double* y0, double* y1) {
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
    for (int64_t d = 0; d < 4; ++d) {
      y0[c + d] = hsum(s[d]);
      y1[c + d] = hsum(s[4 + d]);
    }
  }
  for (; c < cols; ++c) {
    __m256d s0 = _mm256_setzero_pd(), s1 = s0;
    for (int64_t j = 0; j < mp; j += 4) {
      __m256d x = _mm256_loadu_pd(XT + c * mp + j);
      s0 = _mm256_fmadd_pd(_mm256_loadu_pd(q0 + j), x, s0);
      s1 = _mm256_fmadd_pd(_mm256_loadu_pd(q1 + j), x, s1);
    }
    y0[c] = hsum(s0);
    y1[c] = hsum(s1);
  }
}

// Y2T[c] += x0[c] q0 + x1[c] q1
inline void rank2(const double* q0, const double* q1, const double* x0, const double* x1,
                  int64_t cols, int64_t mp, double* Y2T) {
  for (int64_t c = 0; c < cols; ++c) {
    __m256d a = _mm256_set1_pd(x0[c]), b = _mm256_set1_pd(x1[c]);
    double* y = Y2T + c * mp;
    for (int64_t j = 0; j < mp; j += 4) {
      __m256d v = _mm256_fmadd_pd(a, _mm256_loadu_pd(q0 + j), _mm256_loadu_pd(y + j));
      _mm256_storeu_pd(y + j, _mm256_fmadd_pd(b, _mm256_loadu_pd(q1 + j), v));
    }
  }
}

torch::Tensor pad_last(const torch::Tensor& T, int64_t mp) {
  const int64_t m = T.size(-1);
  return m == mp ? T.contiguous() : torch::constant_pad_nd(T, {0, mp - m}, 0.0).contiguous();
}

}  // namespace

// lhs (P, n, k), rhsT (P, k, n), W (E, n, n) or empty, XdT (E, cd, n), XrT (P - E, ko, n),
// Xl (P - E, n, ko); returns Yd (E, n, cd), Y1 (P - E, n, ko), Y2 (P - E, n, ko)
std::vector<torch::Tensor> pair_products(torch::Tensor lhs, torch::Tensor rhsT, torch::Tensor W,
                                         torch::Tensor XdT, torch::Tensor XrT, torch::Tensor Xl,
                                         int64_t E) {
  TORCH_CHECK(lhs.scalar_type() == torch::kDouble, "float64 only");
  lhs = lhs.contiguous();
  Xl = Xl.contiguous();
  const int64_t P = lhs.size(0), n = lhs.size(1), k = lhs.size(2);
  const int64_t m = rhsT.size(2), mp = (m + 3) / 4 * 4;
  rhsT = pad_last(rhsT, mp);  // padded columns give exp(0) = 1 against zero rows of X
  XdT = pad_last(XdT, mp);
  XrT = pad_last(XrT, mp);
  const bool has_w = W.numel() > 0;
  if (has_w) W = pad_last(W, mp);
  const int64_t cd = XdT.size(1), ko = XrT.size(1);
  auto Yd = torch::empty({E, n, cd}, lhs.options());
  auto Y1 = torch::empty({P - E, n, ko}, lhs.options());
  auto Y2T = torch::zeros({P - E, ko, mp}, lhs.options());
  const int64_t cmax = std::max(cd, ko);
  std::vector<double> buf(2 * mp + 2 * cmax);
  double *q0 = buf.data(), *q1 = q0 + mp, *ya = q1 + mp, *yb = ya + cmax;
  const double* L = lhs.data_ptr<double>();
  for (int64_t p = 0; p < P; ++p) {
    const double* RT = rhsT.data_ptr<double>() + p * k * mp;
    for (int64_t i = 0; i < n; i += 2) {
      const bool two = i + 1 < n;
      const double* l0 = L + (p * n + i) * k;
      const double* l1 = two ? l0 + k : l0;
      if (p < E) {
        const double* w0 = has_w ? W.data_ptr<double>() + (p * n + i) * mp : nullptr;
        const double* w1 = has_w && two ? w0 + mp : w0;
        q_rows(l0, l1, RT, k, mp, w0, w1, q0, q1);
        double* y = Yd.data_ptr<double>() + (p * n + i) * cd;
        row_dots(q0, q1, XdT.data_ptr<double>() + p * cd * mp, cd, mp, y, two ? y + cd : yb);
      } else {
        const int64_t o = p - E;
        q_rows(l0, l1, RT, k, mp, nullptr, nullptr, q0, q1);
        if (!two) std::fill(q1, q1 + mp, 0.0);
        double* y = Y1.data_ptr<double>() + (o * n + i) * ko;
        row_dots(q0, q1, XrT.data_ptr<double>() + o * ko * mp, ko, mp, y, two ? y + ko : yb);
        const double* x0 = Xl.data_ptr<double>() + (o * n + i) * ko;
        rank2(q0, q1, x0, two ? x0 + ko : x0, ko, mp, Y2T.data_ptr<double>() + o * ko * mp);
      }
    }
  }
  return {Yd, Y1, Y2T.narrow(2, 0, m).transpose(1, 2).contiguous()};
}

// exp4 over a contiguous float64 tensor, in place (its length a multiple of 4)
torch::Tensor exp_inplace(torch::Tensor x) {
  TORCH_CHECK(x.is_contiguous() && x.numel() % 4 == 0, "contiguous, length a multiple of 4");
  double* v = x.data_ptr<double>();
  for (int64_t j = 0; j < x.numel(); j += 4) _mm256_storeu_pd(v + j, exp4(_mm256_loadu_pd(v + j)));
  return x;
}

// `reps` elementwise products a * b as ATen calls from C++ (the dispatcher, no Python)
void mul_aten(torch::Tensor a, torch::Tensor b, int64_t reps) {
  torch::NoGradGuard no_grad;
  torch::Tensor c;
  for (int64_t r = 0; r < reps; ++r) c = a * b;
}

// the same products as a raw loop into one preallocated output
void mul_raw(torch::Tensor a, torch::Tensor b, int64_t reps) {
  auto c = torch::empty_like(a);
  const double *x = a.data_ptr<double>(), *y = b.data_ptr<double>();
  double* z = c.data_ptr<double>();
  for (int64_t r = 0; r < reps; ++r) {
    for (int64_t j = 0; j < a.numel(); ++j) z[j] = x[j] * y[j];
    asm volatile("" : : "r"(z) : "memory");  // keep every repetition
  }
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("pair_products", &pair_products);
  m.def("exp_inplace", &exp_inplace);
  m.def("mul_aten", &mul_aten);
  m.def("mul_raw", &mul_raw);
}
