// Fused CPU kernel of the Fourier-domain BEV matching (cbev/models/native_matching.py builds, loads and
// calls it; cbev/models/matching.py documents the maths and is the reference it is tested against).
//
// For each (query, aerial) pair it computes, per column kx of the half spectrum: the channel contraction
// P[ky, m] = sum_c A[ky, kx, c] T[kx, ky, c, m] of every rotation m, the partial inverse DFT along the
// rows R[r, m] = sum_ky E[r, ky] P[ky, m] (r < n_t), and at the end the columns
// out[m, r, q] = Re sum_kx R[kx, r, m] G[kx, q]. The work of one pair stays in the core's caches, which
// is what the chain of batched GEMMs of the PyTorch path cannot do at these sizes. A second entry point,
// cbev_template_spectra, transforms each query's rotated templates straight into T's layout.
//
// Loop order: a block of pairs of one query shares each template column kx while it is in L2; four pairs
// at a time share the template's register loads. Vectors of 16 floats run over rotations (contraction,
// rows) and over output columns (columns step); all arrays are planar (real plane, imaginary plane).
//
// Half mode (n_theta a multiple of 32): slice m + n_theta / 2 is slice m turned by 180 degrees about the
// template centre, so with t^ the template's DFT, conj(t^') = w t^ with w = exp(2 pi i (ky + kx)(l_B - 1) / n).
// The contraction then only needs U = sum_c A Re t^ and Z = sum_c A i Im t^ of the first half:
// P_m = U - Z and P_{m + n_theta/2} = w (U + Z), half the multiply-adds.
//
// Threads: OpenMP. Built with GCC and loaded into a PyTorch process, the library binds to the libgomp that
// PyTorch has already loaded (same soname), so it shares PyTorch's thread pool, thread count
// (torch.set_num_threads) and wait policy instead of competing with it (clang's libomp would be a second
// runtime). Every pair is computed by one thread in a fixed order, so results do not depend on the thread
// count. Returns: 0, 1 for sizes the kernel was not built for, 2 when a work buffer cannot be allocated.
#include <atomic>
#include <cstdint>
#include <cstring>
#include <new>
#include <vector>
#ifdef __AVX512F__
#include <immintrin.h>
#endif
#ifdef _OPENMP
#include <omp.h>
#endif

namespace {

typedef float v16 __attribute__((vector_size(64)));

inline v16 splat(float x) { return v16{} + x; }
inline v16 load(const float* p) { v16 v; std::memcpy(&v, p, sizeof v); return v; }
inline void store(float* p, v16 v) { std::memcpy(p, &v, sizeof v); }

// Stores the first min(count, 16) lanes of v (count >= 1): one masked store where AVX-512 is available.
inline void store_first(float* p, v16 v, int count) {
    if (count >= 16) { store(p, v); return; }
#ifdef __AVX512F__
    _mm512_mask_storeu_ps(p, (__mmask16)((1u << count) - 1u), (__m512)v);
#else
    for (int i = 0; i < count; ++i) p[i] = v[i];
#endif
}

struct Sizes {
    int c, n, nx, nt, nth;
    int mt;    // template columns per plane (padded to 16)
    int mp;    // product columns per plane: mt, or 2 mt in half mode
    int rp;    // rows of the partial inverse, n_t padded to 4
    int qp;    // output columns, n_t padded to 16
    int64_t d_stride, d_ky;   // floats per aerial, per frequency row ky (aerial spectra are (ky, kx, c, re/im))
};

constexpr int kPrefetchRows = 2;  // aerial rows are 6 KB apart at paper sizes: too far for the hardware prefetcher

// Product spectra of KB pairs at column kx: P[k][ky][plane][mp].
template <int KB, int MB, bool Half>
void contract(const float* const* a, const float* t_col, const float* phase_col, int kx, const Sizes& s,
              float* P) {
    const int M = s.mt;
    for (int ky = 0; ky < s.n; ++ky) {
        v16 xr_acc[KB][MB], xi_acc[KB][MB], zr_acc[KB][MB], zi_acc[KB][MB];
        for (int k = 0; k < KB; ++k)
            for (int b = 0; b < MB; ++b) xr_acc[k][b] = xi_acc[k][b] = zr_acc[k][b] = zi_acc[k][b] = v16{};
        const float* t = t_col + (int64_t)ky * s.c * M;  // real plane; the imaginary one is t_plane later
        const float* ak[KB];
        for (int k = 0; k < KB; ++k) {
            ak[k] = a[k] + ky * s.d_ky + (int64_t)kx * s.c * 2;
            if (ky + kPrefetchRows < s.n)
                for (int o = 0; o < 2 * s.c; o += 16) __builtin_prefetch(ak[k] + kPrefetchRows * s.d_ky + o);
        }
        const int64_t t_plane = (int64_t)s.n * s.c * M;
        for (int ci = 0; ci < s.c; ++ci, t += M) {
            v16 tr[MB], ti[MB];
            for (int b = 0; b < MB; ++b) { tr[b] = load(t + 16 * b); ti[b] = load(t + t_plane + 16 * b); }
            for (int k = 0; k < KB; ++k) {
                const v16 ar = splat(ak[k][2 * ci]), ai = splat(ak[k][2 * ci + 1]);
                for (int b = 0; b < MB; ++b) {
                    if (Half) {  // U = A Re t^, Z = A i Im t^
                        xr_acc[k][b] += ar * tr[b];
                        xi_acc[k][b] += ai * tr[b];
                        zr_acc[k][b] -= ai * ti[b];
                        zi_acc[k][b] += ar * ti[b];
                    } else {     // P = A T (two accumulators per part keep the FMA chains independent)
                        xr_acc[k][b] += ar * tr[b];
                        zr_acc[k][b] -= ai * ti[b];
                        xi_acc[k][b] += ar * ti[b];
                        zi_acc[k][b] += ai * tr[b];
                    }
                }
            }
        }
        for (int k = 0; k < KB; ++k) {
            float* p = P + ((int64_t)k * s.n + ky) * 2 * s.mp;
            if (Half) {
                const v16 wr = splat(phase_col[2 * ky]), wi = splat(phase_col[2 * ky + 1]);
                for (int b = 0; b < MB; ++b) {
                    const v16 sr = xr_acc[k][b] + zr_acc[k][b], si = xi_acc[k][b] + zi_acc[k][b];
                    store(p + 16 * b, xr_acc[k][b] - zr_acc[k][b]);
                    store(p + s.mp + 16 * b, xi_acc[k][b] - zi_acc[k][b]);
                    store(p + M + 16 * b, wr * sr - wi * si);
                    store(p + s.mp + M + 16 * b, wr * si + wi * sr);
                }
            } else {
                for (int b = 0; b < MB; ++b) {
                    store(p + 16 * b, xr_acc[k][b] + zr_acc[k][b]);
                    store(p + s.mp + 16 * b, xi_acc[k][b] + zi_acc[k][b]);
                }
            }
        }
    }
}

// R[r][kx][plane][mp] = sum_ky E[r][ky] P[ky][plane][mp] for r < rp (E planar: er, ei (rp, n)); R points at
// column kx, rows lie nx columns apart (so that the columns step reads each row's kx in sequence).
template <int MB>
void rows(const float* P, const float* er, const float* ei, const Sizes& s, float* R) {
    const int M = s.mp;
    for (int r0 = 0; r0 < s.rp; r0 += 4) {
        v16 rr[4][MB], ri[4][MB];
        for (int r = 0; r < 4; ++r)
            for (int b = 0; b < MB; ++b) rr[r][b] = ri[r][b] = v16{};
        for (int ky = 0; ky < s.n; ++ky) {
            const float* p = P + (int64_t)ky * 2 * M;
            v16 pr[MB], pi[MB];
            for (int b = 0; b < MB; ++b) { pr[b] = load(p + 16 * b); pi[b] = load(p + M + 16 * b); }
            for (int r = 0; r < 4; ++r) {
                const v16 xr = splat(er[(r0 + r) * s.n + ky]), xi = splat(ei[(r0 + r) * s.n + ky]);
                for (int b = 0; b < MB; ++b) {
                    rr[r][b] += xr * pr[b];
                    rr[r][b] -= xi * pi[b];
                    ri[r][b] += xr * pi[b];
                    ri[r][b] += xi * pr[b];
                }
            }
        }
        for (int r = 0; r < 4; ++r) {
            float* o = R + (int64_t)(r0 + r) * s.nx * 2 * M;
            for (int b = 0; b < MB; ++b) { store(o + 16 * b, rr[r][b]); store(o + M + 16 * b, ri[r][b]); }
        }
    }
}

// out[m][r][q] = sum_kx Rr[r][kx][m] Gr[kx][q] + Ri[r][kx][m] Gi[kx][q] (Gi holds -Im G), m < n_theta.
template <int QB>
void columns(const float* R, const float* gr, const float* gi, const Sizes& s, float* out) {
    const int M = s.mp;
    for (int r = 0; r < s.nt; ++r) {
        for (int m0 = 0; m0 < s.nth; m0 += 8) {
            v16 acc[8][QB];
            for (int j = 0; j < 8; ++j)
                for (int b = 0; b < QB; ++b) acc[j][b] = v16{};
            for (int kx = 0; kx < s.nx; ++kx) {
                const float* x = R + ((int64_t)r * s.nx + kx) * 2 * M + m0;
                v16 g_r[QB], g_i[QB];
                for (int b = 0; b < QB; ++b) {
                    g_r[b] = load(gr + kx * s.qp + 16 * b);
                    g_i[b] = load(gi + kx * s.qp + 16 * b);
                }
                for (int j = 0; j < 8; ++j) {
                    const v16 xr = splat(x[j]), xi = splat(x[M + j]);
                    for (int b = 0; b < QB; ++b) {
                        acc[j][b] += xr * g_r[b];
                        acc[j][b] += xi * g_i[b];
                    }
                }
            }
            const int count = s.nth - m0 < 8 ? s.nth - m0 : 8;
            for (int j = 0; j < count; ++j) {
                float* o = out + ((int64_t)(m0 + j) * s.nt + r) * s.nt;
                for (int b = 0; b < QB; ++b) store_first(o + 16 * b, acc[j][b], s.nt - 16 * b);
            }
        }
    }
}

typedef void (*ContractFn)(const float* const*, const float*, const float*, int, const Sizes&, float*);
typedef void (*RowsFn)(const float*, const float*, const float*, const Sizes&, float*);
typedef void (*ColumnsFn)(const float*, const float*, const float*, const Sizes&, float*);

// Instantiations by vector count (1 .. 4, i.e. up to 64 columns) and, for the contraction, pairs at once.
template <bool Half, int MB>
constexpr ContractFn kContractByPairs[4] = {contract<1, MB, Half>, contract<2, MB, Half>, contract<3, MB, Half>,
                                            contract<4, MB, Half>};
template <bool Half>
constexpr const ContractFn* kContract[4] = {kContractByPairs<Half, 1>, kContractByPairs<Half, 2>,
                                            kContractByPairs<Half, 3>, kContractByPairs<Half, 4>};
constexpr RowsFn kRows[4] = {rows<1>, rows<2>, rows<3>, rows<4>};
constexpr ColumnsFn kColumns[4] = {columns<1>, columns<2>, columns<3>, columns<4>};

}  // namespace

namespace {

// Along x for one column kx: h[plane][y][cm] = sum_x e[plane][x] t[y][x][cm], V vectors of cm at a time.
template <int V>
void template_along_x(const float* t, const float* er, const float* ei, int l, int64_t cm, int64_t cm0,
                      float* h) {
    const int64_t plane = (int64_t)l * cm;
    for (int y = 0; y < l; ++y) {
        v16 hr[V] = {}, hi[V] = {};
        for (int x = 0; x < l; ++x) {
            const v16 a = splat(er[x]), b = splat(ei[x]);
            const float* row = t + ((int64_t)y * l + x) * cm + cm0;
            for (int j = 0; j < V; ++j) {
                const v16 v = load(row + 16 * j);
                hr[j] += a * v;
                hi[j] += b * v;
            }
        }
        for (int j = 0; j < V; ++j) {
            store(h + (int64_t)y * cm + cm0 + 16 * j, hr[j]);
            store(h + plane + (int64_t)y * cm + cm0 + 16 * j, hi[j]);
        }
    }
}

// Along y: o[plane][ky][cm] = (Re, sign Im) of sum_y e[ky][y] h[y][cm] (complex), four rows ky at a time.
template <int V>
void template_along_y(const float* h, const float* er, const float* ei, int l, int n, int64_t cm, int64_t cm0,
                      float sign, float* o) {
    const int64_t plane = (int64_t)l * cm;
    for (int ky0 = 0; ky0 < n; ky0 += 4) {
        v16 sr[4][V] = {}, si[4][V] = {};
        for (int y = 0; y < l; ++y) {
            v16 hr[V], hi[V];
            for (int j = 0; j < V; ++j) {
                hr[j] = load(h + (int64_t)y * cm + cm0 + 16 * j);
                hi[j] = load(h + plane + (int64_t)y * cm + cm0 + 16 * j);
            }
            for (int k = 0; k < 4; ++k) {  // e's rows are zero-padded to a multiple of 4
                const v16 a = splat(er[(ky0 + k) * l + y]), b = splat(ei[(ky0 + k) * l + y]);
                for (int j = 0; j < V; ++j) {
                    sr[k][j] += a * hr[j];
                    sr[k][j] -= b * hi[j];
                    si[k][j] += a * hi[j];
                    si[k][j] += b * hr[j];
                }
            }
        }
        for (int k = 0; k < 4 && ky0 + k < n; ++k)
            for (int j = 0; j < V; ++j) {
                store(o + (int64_t)(ky0 + k) * cm + cm0 + 16 * j, sr[k][j]);
                store(o + ((int64_t)n + ky0 + k) * cm + cm0 + 16 * j, sign * si[k][j]);
            }
    }
}

}  // namespace

// Template spectra for the kernel: rot (Q, n_rot, c, l, l) rotated masked templates; ex (2, nx, l) and
// ey (2, n padded to 4, l) the real and imaginary parts of exp(+2 pi i k x / n); out (Q, nx, 2, n, c, mt) =
// planes (Re S, sign Im S) of S = sum_{y,x} exp(+2 pi i (ky y + kx x) / n) t = conj(t^), sign = -1 in half
// mode (the planes of t^). Slices n_rot .. mt - 1 are zero. Columns kx are spread over the OpenMP threads.
extern "C" int cbev_template_spectra(const float* rot, int64_t q_count, int n_rot, int c, int l, int n,
                                     const float* ex, const float* ey, int mt, int half, float* out) {
    if (mt < 16 || mt % 16 || n_rot < 1 || n_rot > mt) return 1;
    const int nx = n / 2 + 1, n_pad = (n + 3) / 4 * 4;
    const int64_t cm = (int64_t)c * mt;
    const float sign = half ? -1.0f : 1.0f;
    static thread_local std::vector<float> t_buf, h_buf;
    try {
        t_buf.resize((size_t)l * l * cm);  // (y, x, c, m) of one query, slices innermost: shared by the threads
    } catch (const std::bad_alloc&) {
        return 2;
    }
    float* t = t_buf.data();
    std::atomic<int> failed{0};
#pragma omp parallel
    {
        float* h = nullptr;
        try {
            h_buf.resize((size_t)2 * l * cm);  // (plane, y, c, m) of one column kx: each thread its own
            h = h_buf.data();
        } catch (const std::bad_alloc&) {
            failed = 1;
        }
#pragma omp barrier
        // After the barrier every thread sees the same flag: all of them skip the work-sharing loops or none.
        for (int64_t q = 0; q < q_count && !failed; ++q) {
            const float* r = rot + q * n_rot * c * l * l;
#pragma omp for schedule(static)
            for (int y = 0; y < l; ++y)
                for (int x = 0; x < l; ++x)
                    for (int ci = 0; ci < c; ++ci) {
                        float* d = t + (((int64_t)y * l + x) * c + ci) * mt;
                        for (int m = 0; m < mt; ++m)
                            d[m] = m < n_rot ? r[(((int64_t)m * c + ci) * l + y) * l + x] : 0.0f;
                    }
#pragma omp for schedule(static)
            for (int kx = 0; kx < nx; ++kx) {
                float* o = out + (q * nx + kx) * 2 * n * cm;
                const float *exr = ex + kx * l, *exi = ex + (nx + kx) * l, *eyr = ey, *eyi = ey + n_pad * l;
                int64_t cm0 = 0;
                for (; cm0 + 64 <= cm; cm0 += 64) template_along_x<4>(t, exr, exi, l, cm, cm0, h);
                for (; cm0 < cm; cm0 += 16) template_along_x<1>(t, exr, exi, l, cm, cm0, h);
                for (cm0 = 0; cm0 + 32 <= cm; cm0 += 32) template_along_y<2>(h, eyr, eyi, l, n, cm, cm0, sign, o);
                for (; cm0 < cm; cm0 += 16) template_along_y<1>(h, eyr, eyi, l, n, cm, cm0, sign, o);
            }
        }
    }
    return failed ? 2 : 0;
}

// Score volumes of j_count pairs: pair j matches aerial row aerial_index[j] of the aerial spectra `aerial`
// (rows of n x nx x c complex, ky-major) with the templates of query query_index[j] (pairs of one query must
// be adjacent to share work). Templates: (Q, nx, 2, n, c, mt) planar; phase (nx, n, 2), only in half mode;
// inv_rows (2, rp, n); inv_cols (2, nx, qp); out (J, n_theta, n_t, n_t). Each OpenMP thread takes one
// contiguous range of pairs.
extern "C" int cbev_match_pairs(const float* aerial, int64_t aerial_stride, const int64_t* aerial_index,
                                const int64_t* query_index, int64_t j_count, const float* templates,
                                int64_t template_stride, const float* phase, const float* inv_rows,
                                const float* inv_cols, float* out, int c, int n, int nt, int nth, int mt,
                                int half, int block) {
    const int nx = n / 2 + 1;
    Sizes s{c, n, nx, nt, nth, mt, half ? 2 * mt : mt, (nt + 3) / 4 * 4, (nt + 15) / 16 * 16,
            aerial_stride, (int64_t)nx * c * 2};
    if (mt < 16 || mt % 16 || nt < 1 || nth < 1 || s.mp > 64 || s.qp > 64 || block < 1 ||
        (half && 2 * mt != nth) || (!half && mt < nth))
        return 1;
    const RowsFn rows_fn = kRows[s.mp / 16 - 1];  // sizes checked above: 1 .. 4 vectors
    const ColumnsFn columns_fn = kColumns[s.qp / 16 - 1];
    const ContractFn* contract_fn = half ? kContract<true>[mt / 16 - 1] : kContract<false>[mt / 16 - 1];
    const float* er = inv_rows;
    const float* ei = inv_rows + (int64_t)s.rp * n;
    const float* gr = inv_cols;
    const float* gi = inv_cols + (int64_t)nx * s.qp;
    const int64_t p_size = (int64_t)n * 2 * s.mp, r_size = (int64_t)nx * s.rp * 2 * s.mp;
    const int64_t out_size = (int64_t)nth * nt * nt;
    static thread_local std::vector<float> p_buf, r_buf;  // reused across calls: no fresh pages per call
    std::atomic<int> failed{0};
#pragma omp parallel
    {
        int thread = 0, threads = 1;
#ifdef _OPENMP
        thread = omp_get_thread_num();
        threads = omp_get_num_threads();
#endif
        int64_t j0 = j_count * thread / threads, j1 = j_count * (thread + 1) / threads;
        try {
            if ((int64_t)p_buf.size() < 4 * p_size) p_buf.resize(4 * p_size);
            if ((int64_t)r_buf.size() < block * r_size) r_buf.resize(block * r_size);
        } catch (const std::bad_alloc&) {
            failed = 1;
            j1 = j0;  // this thread's pairs are left undone; the call reports the failure
        }
        for (int64_t b0 = j0; b0 < j1;) {
            int64_t b1 = b0 + 1;  // a block: up to `block` adjacent pairs of one query
            while (b1 < j1 && b1 - b0 < block && query_index[b1] == query_index[b0]) ++b1;
            const float* t_query = templates + query_index[b0] * template_stride;
            for (int kx = 0; kx < nx; ++kx) {
                const float* t_col = t_query + (int64_t)kx * 2 * n * c * mt;
                const float* phase_col = half ? phase + (int64_t)kx * n * 2 : nullptr;
                for (int64_t g0 = b0; g0 < b1; g0 += 4) {
                    const int kb = b1 - g0 < 4 ? (int)(b1 - g0) : 4;
                    const float* a[4];
                    for (int k = 0; k < kb; ++k) a[k] = aerial + aerial_index[g0 + k] * aerial_stride;
                    contract_fn[kb - 1](a, t_col, phase_col, kx, s, p_buf.data());
                    for (int k = 0; k < kb; ++k)
                        rows_fn(p_buf.data() + k * p_size, er, ei, s,
                                r_buf.data() + (g0 - b0 + k) * r_size + (int64_t)kx * 2 * s.mp);
                }
            }
            for (int64_t j = b0; j < b1; ++j)
                columns_fn(r_buf.data() + (j - b0) * r_size, gr, gi, s, out + j * out_size);
            b0 = b1;
        }
    }
    return failed ? 2 : 0;
}
