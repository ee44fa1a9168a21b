//! The one matrix kernel the native policy needs, `C (+)= A · B` on strided row-major views,
//! written so that every output element is the same sequence of f32 operations on every
//! x86-64 CPU: `c = init; for k in 0..K { c = fma(a[i,k], b[k,j], c) }`, `k` in order. A fused
//! multiply-add is one correctly rounded IEEE operation, whether the CPU's FMA unit does it
//! (AVX-512 and AVX2 machines all have one) or `fmaf` in software (the fallback), and the SIMD
//! width only decides how many `j` are done side by side, never the order of a sum: every
//! build of the kernel gives bit-identical results — the property candle's run-time-dispatched
//! kernels lack (issue 16's finding 6), and what makes training reproducible across machines.

use std::ops::Range;

/// A row-major matrix view: element `(i, j)` at `data[i * ld + j]`.
#[derive(Clone, Copy)]
pub struct View<'a> {
    pub data: &'a [f32],
    pub ld: usize,
}

impl<'a> View<'a> {
    pub fn new(data: &'a [f32], ld: usize) -> Self {
        View { data, ld }
    }
}

/// `c[i, j] = (accumulate ? c[i, j] : 0) + Σ_k a[i, k] · b[k, j]` for an `m × n` result with
/// inner dimension `k`, `c` row-major with leading dimension `ldc`.
pub fn gemm(m: usize, n: usize, k: usize, a: View, b: View, c: &mut [f32], ldc: usize, accumulate: bool) {
    dispatch::<false>(m, n, k, a, b, c, ldc, Init::of(accumulate))
}

/// `c[i, j] = bias[j] + Σ_k a[i, k] · b[k, j]`: the same operations as copying `bias` into every
/// row of `c` and accumulating (`linear`'s product), without the copy's pass over `c`.
pub fn gemm_bias(m: usize, n: usize, k: usize, a: View, b: View, bias: &[f32], c: &mut [f32], ldc: usize) {
    assert!(bias.len() >= n, "gemm: the bias is shorter than a row");
    dispatch::<false>(m, n, k, a, b, c, ldc, Init::Bias(bias))
}

/// `c (+)= aᵀ b` with `a` stored `k × m` (a weight gradient `doutᵀ x` without copying the
/// transpose), same element order as `gemm`.
pub fn gemm_at(m: usize, n: usize, k: usize, a: View, b: View, c: &mut [f32], ldc: usize, accumulate: bool) {
    dispatch::<true>(m, n, k, a, b, c, ldc, Init::of(accumulate))
}

/// Where a block's accumulators start: zero, the stored `c`, or a bias row.
#[derive(Clone, Copy)]
enum Init<'a> {
    Zero,
    C,
    Bias(&'a [f32]),
}

impl Init<'_> {
    fn of(accumulate: bool) -> Self {
        if accumulate { Init::C } else { Init::Zero }
    }
}

/// The views' bounds, checked once so that the kernels can index without checks.
fn check<const TA: bool>(m: usize, n: usize, k: usize, a: View, b: View, c: &[f32], ldc: usize) {
    let (a_rows, a_cols) = if TA { (k, m) } else { (m, k) };
    assert!(a.ld >= a_cols && b.ld >= n && ldc >= n, "gemm: a leading dimension is shorter than its row");
    assert!(a_rows == 0 || a.data.len() >= (a_rows - 1) * a.ld + a_cols, "gemm: a is shorter than its view");
    assert!(c.len() >= (m - 1) * ldc + n, "gemm: c is shorter than its view");
    assert!(k == 0 || b.data.len() >= (k - 1) * b.ld + n, "gemm: b is shorter than its view");
}

#[allow(clippy::too_many_arguments)]
fn dispatch<const TA: bool>(m: usize, n: usize, k: usize, a: View, b: View, c: &mut [f32], ldc: usize, init: Init) {
    if m == 0 || n == 0 {
        return;
    }
    check::<TA>(m, n, k, a, b, c, ldc);
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX-512F and FMA (checked just above).
            return unsafe { gemm_avx512::<TA>(m, n, k, a, b, c, ldc, init) };
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { gemm_avx2::<TA>(m, n, k, a, b, c, ldc, init) };
        }
    }
    gemm_generic::<8, TA>(m, n, k, a, b, c, ldc, init)
}

/// The kernel with one SIMD-width choice forced (for the test that the widths agree bit for bit).
pub fn gemm_width(width: usize, m: usize, n: usize, k: usize, a: View, b: View, c: &mut [f32], ldc: usize, accumulate: bool) {
    if m == 0 || n == 0 {
        return;
    }
    check::<false>(m, n, k, a, b, c, ldc);
    let init = Init::of(accumulate);
    match width {
        32 => gemm_generic::<32, false>(m, n, k, a, b, c, ldc, init),
        16 => gemm_generic::<16, false>(m, n, k, a, b, c, ldc, init),
        8 => gemm_generic::<8, false>(m, n, k, a, b, c, ldc, init),
        _ => gemm_generic::<1, false>(m, n, k, a, b, c, ldc, init),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn gemm_avx512<const TA: bool>(m: usize, n: usize, k: usize, a: View, b: View, c: &mut [f32], ldc: usize, init: Init) {
    gemm_generic::<32, TA>(m, n, k, a, b, c, ldc, init)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gemm_avx2<const TA: bool>(m: usize, n: usize, k: usize, a: View, b: View, c: &mut [f32], ldc: usize, init: Init) {
    gemm_generic::<16, TA>(m, n, k, a, b, c, ldc, init)
}

// Four rows (six, 12 AVX2 accumulators, measured slower here: the compiler spills them).
const MR: usize = 4;

/// Rows of `k` per pass. Between passes each element waits in `c` (an f32 store and load are
/// exact, so its sum is the same sequence of operations); within one, a block's panels of `a`
/// and `b` stay in the L1 cache instead of streaming the whole `k` (a weight gradient's `k` is
/// a chunk's 608 token rows) from L2 for every block.
const KC: usize = 64;

/// Blocks of `MR` rows × `NR` columns accumulated in registers over `KC` rows of `k` at a time;
/// the column tail in blocks of 8 and 4, then one column at a time; then the row tail the same
/// way. Every path gives each element the same sequence of operations.
#[inline(always)]
fn gemm_generic<const NR: usize, const TA: bool>(m: usize, n: usize, k: usize, a: View, b: View, c: &mut [f32], ldc: usize, init: Init) {
    let m_main = m / MR * MR;
    let mut k0 = 0;
    loop {
        let ks = k0..k.min(k0 + KC);
        let init = if k0 == 0 { init } else { Init::C };
        for i0 in (0..m_main).step_by(MR) {
            row_block::<MR, NR, TA>(i0, n, ks.clone(), a, b, c, ldc, init);
        }
        for i in m_main..m {
            row_block::<1, NR, TA>(i, n, ks.clone(), a, b, c, ldc, init);
        }
        k0 = ks.end;
        if k0 >= k {
            break;
        }
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn row_block<const R: usize, const NR: usize, const TA: bool>(i0: usize, n: usize, ks: Range<usize>, a: View, b: View, c: &mut [f32], ldc: usize, init: Init) {
    let mut j = 0;
    while j + NR <= n {
        block::<R, NR, TA>(i0, j, ks.clone(), a, b, c, ldc, init);
        j += NR;
    }
    if NR > 8 {
        while j + 8 <= n {
            block::<R, 8, TA>(i0, j, ks.clone(), a, b, c, ldc, init);
            j += 8;
        }
    }
    if NR > 4 {
        while j + 4 <= n {
            block::<R, 4, TA>(i0, j, ks.clone(), a, b, c, ldc, init);
            j += 4;
        }
    }
    while j < n {
        block::<R, 1, TA>(i0, j, ks.clone(), a, b, c, ldc, init);
        j += 1;
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn block<const R: usize, const W: usize, const TA: bool>(i0: usize, j0: usize, ks: Range<usize>, a: View, b: View, c: &mut [f32], ldc: usize, init: Init) {
    let mut acc = [[0.0f32; W]; R];
    match init {
        Init::Zero => {}
        Init::C => {
            for (r, row) in acc.iter_mut().enumerate() {
                row.copy_from_slice(&c[(i0 + r) * ldc + j0..][..W]);
            }
        }
        Init::Bias(bias) => {
            for row in acc.iter_mut() {
                row.copy_from_slice(&bias[j0..][..W]);
            }
        }
    }
    // SAFETY: `check` made sure that `a` holds `m × k` (or, transposed, `k × m`) at stride
    // `a.ld` and `b` rows `0..k` × columns `0..n`; this block reads rows `i0..i0 + R <= m` of
    // `a` (columns when transposed) and columns `j0..j0 + W <= n` of `b`, over `ks` within `0..k`.
    // Pointers advance by a stride per `kk` (no index arithmetic in the loop: with debug
    // builds' overflow checks it kept the loop from vectorising).
    unsafe {
        let k0 = ks.start;
        let mut bp = b.data.as_ptr().add(k0 * b.ld + j0);
        // Transposed: row `kk` of the stored `a` holds this block's R values side by side.
        let (mut ap, a_step, a_row) = if TA { (a.data.as_ptr().add(k0 * a.ld + i0), a.ld, 1) } else { (a.data.as_ptr().add(i0 * a.ld + k0), 1, a.ld) };
        for _ in ks {
            let brow = &*(bp as *const [f32; W]);
            let mut av_at = ap;
            for row in acc.iter_mut() {
                let av = *av_at;
                for (x, bv) in row.iter_mut().zip(brow) {
                    *x = av.mul_add(*bv, *x);
                }
                av_at = av_at.add(a_row);
            }
            bp = bp.add(b.ld);
            ap = ap.add(a_step);
        }
    }
    for (r, row) in acc.iter().enumerate() {
        c[(i0 + r) * ldc + j0..][..W].copy_from_slice(row);
    }
}

/// `out[j, i] = x[i, j]` for an `rows × cols` matrix (a copy so that a product can read a
/// transpose with unit stride).
pub fn transpose(x: &[f32], rows: usize, cols: usize, ld: usize, out: &mut Vec<f32>) {
    out.clear();
    out.resize(rows * cols, 0.0);
    for i in 0..rows {
        for j in 0..cols {
            out[j * rows + i] = x[i * ld + j];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, n: usize, k: usize, a: &[f32], b: &[f32]) -> Vec<f64> {
        (0..m * n).map(|e| (0..k).map(|kk| a[(e / n) * k + kk] as f64 * b[kk * n + e % n] as f64).sum()).collect()
    }

    fn data(len: usize, seed: u32) -> Vec<f32> {
        (0..len).map(|i| (((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32 / (1u32 << 24) as f32) - 0.5).collect()
    }

    #[test]
    fn matches_a_double_precision_product_and_every_width_agrees_bit_for_bit() {
        for &(m, n, k) in &[(1, 1, 1), (5, 19, 32), (9, 192, 64), (19, 19, 32), (3, 6, 128), (130, 65, 7)] {
            let (a, b) = (data(m * k, 1), data(k * n, 7));
            let want = naive(m, n, k, &a, &b);
            let mut outs = Vec::new();
            for w in [1, 8, 16, 32] {
                let mut c = vec![0.0; m * n];
                gemm_width(w, m, n, k, View::new(&a, k), View::new(&b, n), &mut c, n, false);
                for (x, y) in c.iter().zip(&want) {
                    assert!((*x as f64 - y).abs() < 1e-4, "{m}x{n}x{k}: {x} vs {y}");
                }
                outs.push(c);
            }
            let mut c = vec![0.0; m * n];
            gemm(m, n, k, View::new(&a, k), View::new(&b, n), &mut c, n, false);
            outs.push(c);
            assert!(outs.windows(2).all(|p| p[0] == p[1]), "{m}x{n}x{k}: the widths differ");
        }
    }

    #[test]
    fn the_transposed_a_product_equals_the_product_of_the_copied_transpose() {
        let (m, n, k) = (13, 37, 50);
        let (at, b) = (data(k * m, 3), data(k * n, 5));
        let mut a = Vec::new();
        transpose(&at, k, m, m, &mut a);
        let (mut c1, mut c2) = (vec![0.5; m * n], vec![0.5; m * n]);
        gemm(m, n, k, View::new(&a, k), View::new(&b, n), &mut c1, n, true);
        gemm_at(m, n, k, View::new(&at, m), View::new(&b, n), &mut c2, n, true);
        assert_eq!(c1, c2);
    }

    #[test]
    fn every_element_is_one_in_order_fma_chain_across_passes_and_inits() {
        // k spans several passes of KC rows (a weight gradient's shape); the contract the
        // trained weights' reproducibility rests on is exact equality with the scalar chain.
        let (m, n, k) = (10, 21, 3 * KC + 5);
        let (a, at, b, bias, c0) = (data(m * k, 11), data(k * m, 12), data(k * n, 13), data(n, 14), data(m * n, 15));
        let chain = |i: usize, j: usize, init: f32, t: bool| (0..k).fold(init, |c, kk| (if t { at[kk * m + i] } else { a[i * k + kk] }).mul_add(b[kk * n + j], c));
        for t in [false, true] {
            let av = if t { View::new(&at, m) } else { View::new(&a, k) };
            let run = |init: Init, c: &mut Vec<f32>| if t { dispatch::<true>(m, n, k, av, View::new(&b, n), c, n, init) } else { dispatch::<false>(m, n, k, av, View::new(&b, n), c, n, init) };
            for (name, init) in [("zero", Init::Zero), ("c", Init::C), ("bias", Init::Bias(&bias))] {
                let mut c = c0.clone();
                run(init, &mut c);
                for (e, got) in c.iter().enumerate() {
                    let (i, j) = (e / n, e % n);
                    let start = match name {
                        "zero" => 0.0,
                        "c" => c0[e],
                        _ => bias[j],
                    };
                    assert_eq!(got.to_bits(), chain(i, j, start, t).to_bits(), "transposed {t}, init {name}, element ({i}, {j})");
                }
            }
        }
    }

    #[test]
    fn accumulates_into_strided_views() {
        // A 2×3 block of a 4-wide buffer times a 3×2 block of a 5-wide one, added to c.
        let a = [1.0, 2.0, 3.0, 9.0, 4.0, 5.0, 6.0, 9.0];
        let b = [1.0, 0.0, 9.0, 9.0, 9.0, 0.0, 1.0, 9.0, 9.0, 9.0, 1.0, 1.0, 9.0, 9.0, 9.0];
        let mut c = [10.0, 20.0, 30.0, 40.0];
        gemm(2, 2, 3, View::new(&a, 4), View::new(&b, 5), &mut c, 2, true);
        assert_eq!(c, [14.0, 25.0, 40.0, 51.0]);
    }
}
