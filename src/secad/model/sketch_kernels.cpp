// Fused CPU kernels for the sketch heads' fast path (secad/model/sketch_mlp.py).
//
// Each kernel makes one pass over a (H, N, W) activation: H heads, N points, W features, row-major.
// Softplus with a large beta runs in float with short polynomials instead of libm's exp and log1p:
//   softplus(x) = (max(t, 0) + log1p(exp(-|t|))) / beta,  t = beta x
// and its slope is taken from the saved output y rather than the input:
//   d softplus / dx = sigmoid(t) = 1 - exp(-beta y),
// so the backward needs neither the pre-activation nor a second log. No output or intermediate is
// subnormal (exp's argument is floored at -80): subnormal operands slow the arithmetic by a large
// factor wherever DAZ is off. Storage is float or bfloat16; arithmetic is float. The kernels need
// AVX-512 (F, BW, DQ, VL); without it this file does not compile and the caller uses the PyTorch
// version of the same functions.

#include <torch/extension.h>

#include <ATen/Parallel.h>
#include <immintrin.h>

#include <cfloat>
#include <cstdint>

#if !defined(__AVX512F__) || !defined(__AVX512BW__) || !defined(__AVX512DQ__) || !defined(__AVX512VL__)
#error "the sketch-head kernels need AVX-512 F, BW, DQ and VL"
#endif

namespace {

constexpr int64_t kLanes = 16;  // floats per vector

using bf16 = at::BFloat16;

inline __m512 splat(float value) { return _mm512_set1_ps(value); }

// ---- storage -------------------------------------------------------------------------------------------

inline __m512 load(const float* p) { return _mm512_loadu_ps(p); }

inline __m512 load(const bf16* p) {
  const __m512i wide = _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p)));
  return _mm512_castsi512_ps(_mm512_slli_epi32(wide, 16));
}

// Round to nearest even, as PyTorch's float -> bfloat16 conversion; NaN stays NaN.
inline __m256i to_bf16(__m512 v) {
#if defined(__AVX512BF16__)
  return reinterpret_cast<__m256i>(_mm512_cvtneps_pbh(v));
#else
  const __m512i bits = _mm512_castps_si512(v);
  const __m512i odd = _mm512_and_si512(_mm512_srli_epi32(bits, 16), _mm512_set1_epi32(1));
  __m512i rounded = _mm512_add_epi32(bits, _mm512_add_epi32(odd, _mm512_set1_epi32(0x7FFF)));
  rounded = _mm512_mask_mov_epi32(rounded, _mm512_cmp_ps_mask(v, v, _CMP_UNORD_Q), _mm512_set1_epi32(0x7FC00000));
  return _mm512_cvtepi32_epi16(_mm512_srli_epi32(rounded, 16));
#endif
}

inline void store(float* p, __m512 v) { _mm512_storeu_ps(p, v); }
inline void store(bf16* p, __m512 v) { _mm256_storeu_si256(reinterpret_cast<__m256i*>(p), to_bf16(v)); }
inline void store_masked(float* p, __mmask16 mask, __m512 v) { _mm512_mask_storeu_ps(p, mask, v); }
inline void store_masked(bf16* p, __mmask16 mask, __m512 v) { _mm256_mask_storeu_epi16(p, mask, to_bf16(v)); }

// ---- arithmetic ----------------------------------------------------------------------------------------
//
// Polynomial degrees follow the storage: with bfloat16 (8 significant bits) relative errors of ~1e-5
// vanish in the rounding, so the bfloat16 kernels use shorter polynomials than the float ones (whose
// errors stay near 1e-7). Coefficients: near-minimax fits (Lawson's iteration on Chebyshev nodes).

template <typename S>
struct Precise;  // float storage: about float precision

template <>
struct Precise<float> {
  static constexpr bool value = true;
};
template <>
struct Precise<bf16> {
  static constexpr bool value = false;
};

// Arguments of exp are kept above -80 so that no intermediate is subnormal: subnormal operands slow
// the arithmetic when DAZ is off, as it is in PyTorch's worker threads.
constexpr float kExpFloor = -80.0f;

// Splits t = k ln 2 + r, |r| <= ln(2) / 2, k integral; in two parts (Cody and Waite) for float storage,
// where the rounding of ln 2 times |k| <= 116 would otherwise show.
template <bool precise>
inline __m512 reduce(__m512 t, __m512* k) {
  *k = _mm512_roundscale_ps(_mm512_mul_ps(t, splat(1.44269504f)), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  if constexpr (!precise) return _mm512_fnmadd_ps(*k, splat(0.69314718f), t);
  const __m512 r = _mm512_fnmadd_ps(*k, splat(0.693359375f), t);
  return _mm512_fnmadd_ps(*k, splat(-2.12194440e-4f), r);
}

// exp(r) for |r| <= ln(2) / 2: relative error 1.9e-9 (float) or 2.6e-6 (bfloat16).
template <bool precise>
inline __m512 exp_reduced(__m512 r) {
  __m512 p;
  if constexpr (precise) {
    p = splat(0.0013836846f);
    p = _mm512_fmadd_ps(p, r, splat(0.008374816f));
    p = _mm512_fmadd_ps(p, r, splat(0.041668225f));
    p = _mm512_fmadd_ps(p, r, splat(0.1666642f));
    p = _mm512_fmadd_ps(p, r, splat(0.4999999f));
    p = _mm512_fmadd_ps(p, r, splat(1.0f));
    p = _mm512_fmadd_ps(p, r, splat(1.0f));
  } else {
    p = splat(0.041458607f);
    p = _mm512_fmadd_ps(p, r, splat(0.16790907f));
    p = _mm512_fmadd_ps(p, r, splat(0.5000436f));
    p = _mm512_fmadd_ps(p, r, splat(0.9999634f));
    p = _mm512_fmadd_ps(p, r, splat(0.9999993f));
  }
  return p;
}

// expm1(r) for |r| <= ln(2) / 2, without cancellation near 0: relative error ~1e-8 or 1.5e-5.
template <bool precise>
inline __m512 expm1_reduced(__m512 r) {
  __m512 p;
  if constexpr (precise) {
    p = splat(0.00019841251f);
    p = _mm512_fmadd_ps(p, r, splat(0.0013941005f));
    p = _mm512_fmadd_ps(p, r, splat(0.008333403f));
    p = _mm512_fmadd_ps(p, r, splat(0.041666355f));
    p = _mm512_fmadd_ps(p, r, splat(0.16666666f));
    p = _mm512_fmadd_ps(p, r, splat(0.5f));
    p = _mm512_fmadd_ps(p, r, splat(1.0f));
  } else {
    p = splat(0.041666586f);
    p = _mm512_fmadd_ps(p, r, splat(0.16766714f));
    p = _mm512_fmadd_ps(p, r, splat(0.5000125f));
    p = _mm512_fmadd_ps(p, r, splat(0.9999851f));
  }
  return _mm512_mul_ps(p, r);
}

// log(1 + u) for 0 <= u <= 1 as 2 atanh(s), s = u / (2 + u) <= 1/3: relative error 1.6e-7 or 7.2e-6
// (the bfloat16 kernels keep rcp14's 2^-14 without a Newton step).
template <bool precise>
inline __m512 log1p_unit(__m512 u) {
  const __m512 d = _mm512_add_ps(u, splat(2.0f));
  __m512 inverse = _mm512_rcp14_ps(d);
  if constexpr (precise) inverse = _mm512_mul_ps(inverse, _mm512_fnmadd_ps(d, inverse, splat(2.0f)));
  const __m512 s = _mm512_mul_ps(u, inverse);
  const __m512 s2 = _mm512_mul_ps(s, s);
  __m512 q;
  if constexpr (precise) {
    q = splat(0.17113025f);
    q = _mm512_fmadd_ps(q, s2, splat(0.19794731f));
    q = _mm512_fmadd_ps(q, s2, splat(0.33338f));
    q = _mm512_fmadd_ps(q, s2, splat(0.9999998f));
  } else {
    q = splat(0.22648516f);
    q = _mm512_fmadd_ps(q, s2, splat(0.33218983f));
    q = _mm512_fmadd_ps(q, s2, splat(1.0000072f));
  }
  return _mm512_mul_ps(_mm512_add_ps(s, s), q);
}

// log(1 + e) for 0 <= e <= 1: float storage as log1p_unit; bfloat16 as e P(e), P of degree 4
// (relative error 5.7e-5).
template <bool precise>
inline __m512 log1p_small(__m512 e) {
  if constexpr (precise) return log1p_unit<true>(e);
  __m512 p = splat(0.041347284f);
  p = _mm512_fmadd_ps(p, e, splat(-0.15742716f));
  p = _mm512_fmadd_ps(p, e, splat(0.30630091f));
  p = _mm512_fmadd_ps(p, e, splat(-0.49697781f));
  p = _mm512_fmadd_ps(p, e, splat(0.99994326f));
  return _mm512_mul_ps(p, e);
}

// softplus(x) = (max(t, 0) + log1p(exp(-|t|))) / beta, t = beta x. exp's argument is floored at -80, so
// a very negative x gives about 2e-37 rather than a subnormal or zero. NaN stays NaN (max with the
// NaN second returns it).
template <bool precise>
inline __m512 softplus(__m512 x, float beta, float inverse_beta) {
  const __m512 t = _mm512_mul_ps(x, splat(beta));
  const __m512 minus_abs = _mm512_max_ps(_mm512_or_ps(t, splat(-0.0f)), splat(kExpFloor));
  __m512 k;
  const __m512 r = reduce<precise>(minus_abs, &k);
  const __m512 tail = log1p_small<precise>(_mm512_scalef_ps(exp_reduced<precise>(r), k));
  return _mm512_mul_ps(_mm512_add_ps(_mm512_max_ps(_mm512_setzero_ps(), t), tail), splat(inverse_beta));
}

// The slope sigmoid(beta x) from y = softplus(x): 1 - exp(-v), v = beta y >= 0. With -v = k ln 2 + r,
// 1 - exp(-v) = (1 - 2^k) - 2^k expm1(r), which does not cancel for small v. v is capped at 80, where
// the slope is 1 to float precision.
template <bool precise>
inline __m512 softplus_slope(__m512 y, float beta) {
  const __m512 t = _mm512_max_ps(_mm512_mul_ps(y, splat(-beta)), splat(kExpFloor));
  __m512 k;
  const __m512 r = reduce<precise>(t, &k);
  const __m512 power = _mm512_scalef_ps(splat(1.0f), k);
  return _mm512_fnmadd_ps(power, expm1_reduced<precise>(r), _mm512_sub_ps(splat(1.0f), power));
}

// In-register transpose of 16 rows of 16 floats: row i of the result is column i of the input.
inline void transpose16(__m512 rows[16]) {
  __m512 t[16];
  for (int g = 0; g < 16; g += 4) {
    t[g] = _mm512_unpacklo_ps(rows[g], rows[g + 1]);
    t[g + 1] = _mm512_unpackhi_ps(rows[g], rows[g + 1]);
    t[g + 2] = _mm512_unpacklo_ps(rows[g + 2], rows[g + 3]);
    t[g + 3] = _mm512_unpackhi_ps(rows[g + 2], rows[g + 3]);
  }
  __m512 s[16];
  for (int g = 0; g < 16; g += 4) {
    const __m512d a = _mm512_castps_pd(t[g]), b = _mm512_castps_pd(t[g + 1]);
    const __m512d c = _mm512_castps_pd(t[g + 2]), d = _mm512_castps_pd(t[g + 3]);
    s[g] = _mm512_castpd_ps(_mm512_unpacklo_pd(a, c));
    s[g + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(a, c));
    s[g + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(b, d));
    s[g + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(b, d));
  }
  // s[4 g + c], 128-bit lane l, holds rows 4 g .. 4 g + 3 of column 4 l + c.
  for (int c = 0; c < 4; ++c) {
    const __m512 u0 = _mm512_shuffle_f32x4(s[c], s[4 + c], 0x44);
    const __m512 u1 = _mm512_shuffle_f32x4(s[c], s[4 + c], 0xEE);
    const __m512 u2 = _mm512_shuffle_f32x4(s[8 + c], s[12 + c], 0x44);
    const __m512 u3 = _mm512_shuffle_f32x4(s[8 + c], s[12 + c], 0xEE);
    rows[c] = _mm512_shuffle_f32x4(u0, u2, 0x88);
    rows[4 + c] = _mm512_shuffle_f32x4(u0, u2, 0xDD);
    rows[8 + c] = _mm512_shuffle_f32x4(u1, u3, 0x88);
    rows[12 + c] = _mm512_shuffle_f32x4(u1, u3, 0xDD);
  }
}

// ---- work split ----------------------------------------------------------------------------------------

constexpr int64_t kTileRows = 32;  // a transposed tile row is 32 bfloat16 values = one 64-byte cache line
constexpr int64_t kRowGrain = 64;  // rows per parallel task at the least

// The (head, first row) tiles of kTileRows rows; a tile never spans two heads.
struct Tiles {
  int64_t heads, rows, per_head;
  Tiles(int64_t heads_, int64_t rows_) : heads(heads_), rows(rows_), per_head((rows_ + kTileRows - 1) / kTileRows) {}
  int64_t count() const { return heads * per_head; }
  int64_t head(int64_t tile) const { return tile / per_head; }
  int64_t first_row(int64_t tile) const { return (tile % per_head) * kTileRows; }
  int64_t valid(int64_t tile) const { return std::min(kTileRows, rows - first_row(tile)); }
};

// Software prefetch: these kernels do enough arithmetic per cache line that the out-of-order window
// covers only a few lines, so without it they wait on memory at a fraction of its bandwidth.
constexpr int64_t kAheadRows = 4;  // row-by-row kernels fetch this many rows ahead

template <typename T>
inline void prefetch(const T* p) {
  _mm_prefetch(reinterpret_cast<const char*>(p), _MM_HINT_T0);
}

// Prefetches the part `column` of `width` (of kLanes) of `bytes` bytes starting at p, one line per 64 bytes.
inline void prefetch_share(const void* p, int64_t bytes, int64_t column, int64_t width) {
  const char* base = static_cast<const char*>(p);
  const int64_t lines = (bytes + 63) / 64, blocks = width / kLanes, block = column / kLanes;
  const int64_t first = lines * block / blocks, last = lines * (block + 1) / blocks;
  for (int64_t line = first; line < last; ++line) _mm_prefetch(base + line * 64, _MM_HINT_T1);
}

inline bool aligned64(const void* p) { return (reinterpret_cast<uintptr_t>(p) & 63u) == 0; }

// Writes 32 rows (two transposed 16 x 16 blocks, `valid` of the rows real) as 16 rows of out_t, each
// `stride` apart. Whole cache lines go out as streaming stores: the transpose is read again only in
// the backward pass, and a partial line written through the cache would first be read from memory.
inline void write_transposed(bf16* out_t, int64_t stride, __m512 (&block)[2][16], int64_t valid) {
  const __mmask32 mask = valid >= 32 ? ~__mmask32(0) : __mmask32((1ull << valid) - 1ull);
  for (int64_t i = 0; i < kLanes; ++i) {
    const __m512i line = _mm512_inserti64x4(_mm512_castsi256_si512(to_bf16(block[0][i])), to_bf16(block[1][i]), 1);
    bf16* at = out_t + i * stride;
    if (valid >= 32 && aligned64(at)) {
      _mm512_stream_si512(reinterpret_cast<__m512i*>(at), line);
    } else {
      _mm512_mask_storeu_epi16(at, mask, line);
    }
  }
}

inline void write_transposed(float* out_t, int64_t stride, __m512 (&block)[2][16], int64_t valid) {
  for (int half = 0; half < 2; ++half) {
    const int64_t count = std::max<int64_t>(0, std::min<int64_t>(kLanes, valid - half * kLanes));
    const __mmask16 mask = count >= kLanes ? __mmask16(0xFFFF) : __mmask16((1u << count) - 1u);
    for (int64_t i = 0; i < kLanes; ++i) {
      float* at = out_t + i * stride + half * kLanes;
      if (count == kLanes && aligned64(at)) {
        _mm512_stream_ps(at, block[half][i]);
      } else if (count > 0) {
        _mm512_mask_storeu_ps(at, mask, block[half][i]);
      }
    }
  }
}

// One 16-column block of a tile: value(n) gives row n's 16 floats, stored into out (row-major) and,
// transposed, into out_t when it is not null.
template <typename S, typename Value>
inline void tile_block(const Value& value, S* out, S* out_t, int64_t h, int64_t row, int64_t valid, int64_t column,
                       int64_t rows, int64_t width) {
  __m512 block[2][16];
  for (int half = 0; half < 2; ++half) {
    for (int r = 0; r < kLanes; ++r) {
      const int64_t local = half * kLanes + r;
      if (local < valid) {
        block[half][r] = value(row + local);
        store(out + (h * rows + row + local) * width + column, block[half][r]);
      } else {
        block[half][r] = _mm512_setzero_ps();
      }
    }
  }
  if (out_t == nullptr) return;
  transpose16(block[0]);
  transpose16(block[1]);
  write_transposed(out_t + (h * width + column) * rows + row, rows, block, valid);
}

void check_rows(const torch::Tensor& t, int64_t heads, int64_t rows, int64_t width, const char* name) {
  TORCH_CHECK(t.dim() == 3 && t.size(0) == heads && t.size(1) == rows && t.size(2) == width, name, ": expected (",
              heads, ", ", rows, ", ", width, "), got ", t.sizes());
  TORCH_CHECK(t.is_contiguous() && t.device().is_cpu(), name, ": expected a contiguous CPU tensor");
}

void check_float(const torch::Tensor& t, const char* name) {
  TORCH_CHECK(t.scalar_type() == at::kFloat && t.is_contiguous() && t.device().is_cpu(), name,
              ": expected a contiguous float CPU tensor");
}

// ---- forward -------------------------------------------------------------------------------------------

template <typename S>
void first_forward_impl(const float* xy, const float* weight, const float* condition, int64_t heads, int64_t rows,
                        int64_t width, int64_t points, int64_t batch, float beta, S* out, S* out_t) {
  const Tiles tiles(heads, rows);
  const float inverse_beta = 1.0f / beta;
  at::parallel_for(0, tiles.count(), 1, [&](int64_t begin, int64_t end) {
    for (int64_t tile = begin; tile < end; ++tile) {
      const int64_t h = tiles.head(tile), row = tiles.first_row(tile), valid = tiles.valid(tile);
      const float* wx = weight + h * 2 * width;
      const float* wy = wx + width;
      for (int64_t column = 0; column < width; column += kLanes) {
        const __m512 x_weight = load(wx + column), y_weight = load(wy + column);
        const auto value = [&](int64_t n) {
          const float* point = xy + (h * rows + n) * 2;
          const __m512 c = load(condition + (h * batch + n / points) * width + column);
          const __m512 pre = _mm512_fmadd_ps(splat(point[0]), x_weight, _mm512_fmadd_ps(splat(point[1]), y_weight, c));
          return softplus<Precise<S>::value>(pre, beta, inverse_beta);
        };
        tile_block(value, out, out_t, h, row, valid, column, rows, width);
      }
    }
    _mm_sfence();
  });
}

template <typename S>
void hidden_forward_impl(S* pre, const float* bias, int64_t heads, int64_t rows, int64_t width, float beta, S* out_t,
                         const float* out_weight, float* distance) {
  const float inverse_beta = 1.0f / beta;
  if (out_t == nullptr) {
    // Row by row, with the output layer's dot product while the row is in registers.
    at::parallel_for(0, heads * rows, kRowGrain, [&](int64_t begin, int64_t end) {
      for (int64_t index = begin; index < end; ++index) {
        const int64_t h = index / rows;
        S* line = pre + index * width;
        const bool ahead = index + kAheadRows < end;
        __m512 dot = _mm512_setzero_ps();
        for (int64_t column = 0; column < width; column += kLanes) {
          if (ahead) prefetch(line + kAheadRows * width + column);
          const __m512 y = softplus<Precise<S>::value>(_mm512_add_ps(load(line + column), load(bias + h * width + column)),
                                                       beta, inverse_beta);
          store(line + column, y);
          if (distance != nullptr) dot = _mm512_fmadd_ps(y, load(out_weight + h * width + column), dot);
        }
        if (distance != nullptr) distance[index] = _mm512_reduce_add_ps(dot);
      }
    });
    return;
  }
  const Tiles tiles(heads, rows);
  at::parallel_for(0, tiles.count(), 1, [&](int64_t begin, int64_t end) {
    for (int64_t tile = begin; tile < end; ++tile) {
      const int64_t h = tiles.head(tile), row = tiles.first_row(tile), valid = tiles.valid(tile);
      const int64_t next_rows = tile + 1 < tiles.count() ? tiles.valid(tile + 1) : 0;
      const S* next = pre + (tiles.head(tile + 1 < tiles.count() ? tile + 1 : tile) * rows +
                             tiles.first_row(tile + 1 < tiles.count() ? tile + 1 : tile)) * width;
      for (int64_t column = 0; column < width; column += kLanes) {
        prefetch_share(next, next_rows * width * int64_t(sizeof(S)), column, width);
        const __m512 b = load(bias + h * width + column);
        const auto value = [&](int64_t n) {
          return softplus<Precise<S>::value>(_mm512_add_ps(load(pre + (h * rows + n) * width + column), b), beta,
                                             inverse_beta);
        };
        tile_block(value, pre, out_t, h, row, valid, column, rows, width);
      }
    }
    _mm_sfence();
  });
}

// ---- backward ------------------------------------------------------------------------------------------
// Row by row; each thread sums columns into its own slice of a partial buffer (summed by the caller).

// gradient <- gradient * slope(y), in place; column sums into bias_grad. With out_weight, the incoming
// gradient is the outer product distance_grad[n] * out_weight[j] (the output layer), `gradient` is
// only written, and out_weight_grad[j] gets the sum of y[n, j] * distance_grad[n].
template <typename S>
void softplus_backward_impl(S* gradient, const S* y, int64_t heads, int64_t rows, int64_t width, float beta,
                            float* partial_bias, const float* distance_grad, const float* out_weight,
                            float* partial_out_weight) {
  at::parallel_for(0, heads * rows, kRowGrain, [&](int64_t begin, int64_t end) {
    const int64_t thread = at::get_thread_num();
    for (int64_t index = begin; index < end; ++index) {
      const int64_t h = index / rows;
      float* bias_sums = partial_bias + (thread * heads + h) * width;
      const int64_t offset = index * width;
      const bool ahead = index + kAheadRows < end;
      if (out_weight == nullptr) {
        for (int64_t column = 0; column < width; column += kLanes) {
          if (ahead) {
            prefetch(gradient + offset + kAheadRows * width + column);
            prefetch(y + offset + kAheadRows * width + column);
          }
          const __m512 g = _mm512_mul_ps(load(gradient + offset + column),
                                         softplus_slope<Precise<S>::value>(load(y + offset + column), beta));
          store(gradient + offset + column, g);
          store(bias_sums + column, _mm512_add_ps(load(bias_sums + column), g));
        }
        continue;
      }
      float* weight_sums = partial_out_weight + (thread * heads + h) * width;
      const __m512 d = splat(distance_grad[index]);
      for (int64_t column = 0; column < width; column += kLanes) {
        if (ahead) prefetch(y + offset + kAheadRows * width + column);
        const __m512 activation = load(y + offset + column);
        const __m512 incoming = _mm512_mul_ps(d, load(out_weight + h * width + column));
        const __m512 g = _mm512_mul_ps(incoming, softplus_slope<Precise<S>::value>(activation, beta));
        store(gradient + offset + column, g);
        store(bias_sums + column, _mm512_add_ps(load(bias_sums + column), g));
        store(weight_sums + column, _mm512_fmadd_ps(activation, d, load(weight_sums + column)));
      }
    }
  });
}

// The first layer, pre = x w_x + y w_y + condition[shape]: g = gradient * slope(y) is reduced into the
// gradients of the point (per row), of (w_x, w_y) and of the condition (per shape), never stored.
template <typename S>
void first_backward_impl(const S* gradient, const S* y, const float* xy, const float* weight, int64_t heads,
                         int64_t rows, int64_t width, int64_t points, int64_t batch, float beta, float* xy_grad,
                         float* partial_weight, float* partial_condition) {
  at::parallel_for(0, heads * rows, kRowGrain, [&](int64_t begin, int64_t end) {
    const int64_t thread = at::get_thread_num();
    for (int64_t index = begin; index < end; ++index) {
      const int64_t h = index / rows, n = index % rows;
      const float* wx = weight + h * 2 * width;
      const float* wy = wx + width;
      float* x_sums = partial_weight + (thread * heads + h) * 2 * width;
      float* y_sums = x_sums + width;
      float* c_sums = partial_condition + ((thread * heads + h) * batch + n / points) * width;
      const int64_t offset = index * width;
      const __m512 px = splat(xy[index * 2]), py = splat(xy[index * 2 + 1]);
      __m512 x_dot = _mm512_setzero_ps(), y_dot = _mm512_setzero_ps();
      const bool ahead = index + kAheadRows < end;
      for (int64_t column = 0; column < width; column += kLanes) {
        if (ahead) {
          prefetch(gradient + offset + kAheadRows * width + column);
          prefetch(y + offset + kAheadRows * width + column);
        }
        const __m512 g = _mm512_mul_ps(load(gradient + offset + column),
                                       softplus_slope<Precise<S>::value>(load(y + offset + column), beta));
        x_dot = _mm512_fmadd_ps(g, load(wx + column), x_dot);
        y_dot = _mm512_fmadd_ps(g, load(wy + column), y_dot);
        store(x_sums + column, _mm512_fmadd_ps(g, px, load(x_sums + column)));
        store(y_sums + column, _mm512_fmadd_ps(g, py, load(y_sums + column)));
        store(c_sums + column, _mm512_add_ps(g, load(c_sums + column)));
      }
      xy_grad[index * 2] = _mm512_reduce_add_ps(x_dot);
      xy_grad[index * 2 + 1] = _mm512_reduce_add_ps(y_dot);
    }
  });
}

template <typename F>
void dispatch(const torch::Tensor& t, const F& body) {
  if (t.scalar_type() == at::kFloat) {
    body(static_cast<float*>(nullptr));
  } else if (t.scalar_type() == at::kBFloat16) {
    body(static_cast<bf16*>(nullptr));
  } else {
    TORCH_CHECK(false, "expected float32 or bfloat16 storage, got ", t.scalar_type());
  }
}

int64_t threads() { return at::get_num_threads(); }

}  // namespace

// xy (H, N, 2), weight (H, 2, W), condition (H, B, W) -> softplus(x w_x + y w_y + condition[n / points])
// as (H, N, W) of `like`'s dtype, and its (H, W, N) transpose if `transposed`.
std::vector<torch::Tensor> first_forward(torch::Tensor xy, torch::Tensor weight, torch::Tensor condition,
                                         int64_t points, double beta, torch::Tensor like, bool transposed) {
  check_float(xy, "xy");
  check_float(weight, "weight");
  check_float(condition, "condition");
  const int64_t heads = xy.size(0), rows = xy.size(1), width = weight.size(2), batch = condition.size(1);
  TORCH_CHECK(width % kLanes == 0, "width must be a multiple of 16");
  TORCH_CHECK(rows == points * batch, "rows must be points * batch");
  auto out = torch::empty({heads, rows, width}, like.options());
  auto out_t = transposed ? torch::empty({heads, width, rows}, like.options()) : torch::Tensor();
  dispatch(out, [&](auto tag) {
    using S = std::remove_pointer_t<decltype(tag)>;
    first_forward_impl<S>(xy.data_ptr<float>(), weight.data_ptr<float>(), condition.data_ptr<float>(), heads, rows,
                          width, points, batch, static_cast<float>(beta), reinterpret_cast<S*>(out.data_ptr()),
                          transposed ? reinterpret_cast<S*>(out_t.data_ptr()) : nullptr);
  });
  return {out, transposed ? out_t : torch::empty({0}, like.options())};
}

// pre (H, N, W) <- softplus(pre + bias) in place. Returns its (H, W, N) transpose if `transposed`, and
// with a non-empty out_weight (H, W) the (H, N) products of each row with its head's out_weight.
std::vector<torch::Tensor> hidden_forward(torch::Tensor pre, torch::Tensor bias, double beta, bool transposed,
                                          torch::Tensor out_weight) {
  const int64_t heads = pre.size(0), rows = pre.size(1), width = pre.size(2);
  check_rows(pre, heads, rows, width, "pre");
  check_float(bias, "bias");
  TORCH_CHECK(width % kLanes == 0, "width must be a multiple of 16");
  const bool dot = out_weight.numel() > 0;
  TORCH_CHECK(!(dot && transposed), "the output product is only fused without the transpose");
  if (dot) check_float(out_weight, "out_weight");
  auto out_t = transposed ? torch::empty({heads, width, rows}, pre.options()) : torch::empty({0}, pre.options());
  auto distance = dot ? torch::empty({heads, rows}, bias.options()) : torch::empty({0}, bias.options());
  dispatch(pre, [&](auto tag) {
    using S = std::remove_pointer_t<decltype(tag)>;
    hidden_forward_impl<S>(reinterpret_cast<S*>(pre.data_ptr()), bias.data_ptr<float>(), heads, rows, width,
                           static_cast<float>(beta), transposed ? reinterpret_cast<S*>(out_t.data_ptr()) : nullptr,
                           dot ? out_weight.data_ptr<float>() : nullptr, dot ? distance.data_ptr<float>() : nullptr);
  });
  return {out_t, distance};
}

// gradient (H, N, W) <- gradient * slope(y) in place; returns the bias gradient (H, W).
torch::Tensor softplus_backward(torch::Tensor gradient, torch::Tensor y, double beta) {
  const int64_t heads = y.size(0), rows = y.size(1), width = y.size(2);
  check_rows(y, heads, rows, width, "y");
  check_rows(gradient, heads, rows, width, "gradient");
  TORCH_CHECK(gradient.scalar_type() == y.scalar_type(), "gradient and y must share a dtype");
  auto partial = torch::zeros({threads(), heads, width}, y.options().dtype(at::kFloat));
  dispatch(y, [&](auto tag) {
    using S = std::remove_pointer_t<decltype(tag)>;
    softplus_backward_impl<S>(reinterpret_cast<S*>(gradient.data_ptr()), reinterpret_cast<const S*>(y.data_ptr()), heads,
                              rows, width, static_cast<float>(beta), partial.data_ptr<float>(), nullptr, nullptr,
                              nullptr);
  });
  return partial.sum(0);
}

// The last softplus layer under the output layer distance = y . out_weight + out_bias: from the (H, N)
// distance gradient, returns (the pre-activation gradient (H, N, W) in y's dtype, the bias gradient
// (H, W), the out_weight gradient (H, W)).
std::vector<torch::Tensor> output_backward(torch::Tensor y, torch::Tensor distance_grad, torch::Tensor out_weight,
                                           double beta) {
  const int64_t heads = y.size(0), rows = y.size(1), width = y.size(2);
  check_rows(y, heads, rows, width, "y");
  check_float(distance_grad, "distance_grad");
  check_float(out_weight, "out_weight");
  auto gradient = torch::empty_like(y);
  auto partial_bias = torch::zeros({threads(), heads, width}, y.options().dtype(at::kFloat));
  auto partial_weight = torch::zeros({threads(), heads, width}, y.options().dtype(at::kFloat));
  dispatch(y, [&](auto tag) {
    using S = std::remove_pointer_t<decltype(tag)>;
    softplus_backward_impl<S>(reinterpret_cast<S*>(gradient.data_ptr()), reinterpret_cast<const S*>(y.data_ptr()), heads,
                              rows, width, static_cast<float>(beta), partial_bias.data_ptr<float>(),
                              distance_grad.data_ptr<float>(), out_weight.data_ptr<float>(),
                              partial_weight.data_ptr<float>());
  });
  return {gradient, partial_bias.sum(0), partial_weight.sum(0)};
}

// The first layer's backward: returns the gradients of xy (H, N, 2), weight (H, 2, W), condition (H, B, W).
std::vector<torch::Tensor> first_backward(torch::Tensor gradient, torch::Tensor y, torch::Tensor xy,
                                          torch::Tensor weight, int64_t points, int64_t batch, double beta) {
  const int64_t heads = y.size(0), rows = y.size(1), width = y.size(2);
  check_rows(y, heads, rows, width, "y");
  check_rows(gradient, heads, rows, width, "gradient");
  check_float(xy, "xy");
  check_float(weight, "weight");
  TORCH_CHECK(gradient.scalar_type() == y.scalar_type(), "gradient and y must share a dtype");
  TORCH_CHECK(rows == points * batch, "rows must be points * batch");
  auto xy_grad = torch::empty({heads, rows, 2}, xy.options());
  auto partial_weight = torch::zeros({threads(), heads, 2, width}, xy.options());
  auto partial_condition = torch::zeros({threads(), heads, batch, width}, xy.options());
  dispatch(y, [&](auto tag) {
    using S = std::remove_pointer_t<decltype(tag)>;
    first_backward_impl<S>(reinterpret_cast<const S*>(gradient.data_ptr()), reinterpret_cast<const S*>(y.data_ptr()),
                           xy.data_ptr<float>(), weight.data_ptr<float>(), heads, rows, width, points, batch,
                           static_cast<float>(beta), xy_grad.data_ptr<float>(), partial_weight.data_ptr<float>(),
                           partial_condition.data_ptr<float>());
  });
  return {xy_grad, partial_weight.sum(0), partial_condition.sum(0)};
}

// Flush-to-zero and denormals-are-zero on or off on every intra-op worker thread as well as the caller:
// torch.set_flush_denormal sets only the calling thread's control register, so without this the share
// of an operator that a worker thread computes keeps IEEE subnormals.
void set_flush_denormal_all_threads(bool on) {
  const int64_t count = at::get_num_threads();
  at::parallel_for(0, count, 1, [&](int64_t, int64_t) { at::globalContext().setFlushDenormal(on); });
  at::globalContext().setFlushDenormal(on);
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("first_forward", &first_forward);
  m.def("hidden_forward", &hidden_forward);
  m.def("softplus_backward", &softplus_backward);
  m.def("output_backward", &output_backward);
  m.def("first_backward", &first_backward);
  m.def("set_flush_denormal_all_threads", &set_flush_denormal_all_threads);
}
