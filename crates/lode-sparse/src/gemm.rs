//! GEMM micro-kernels with indirect rows: the "gather" and "scatter" of gather-GEMM-scatter
//! happen inside the kernels through row pointers, so no gathered copy is ever materialised.
//!
//! Two shapes:
//! - [`rows_fma`]: `C[r] += A[r] · W` for up to 4 rows `r`, where each `A[r]` (length `kdim`)
//!   and `C[r]` (length `n`) is a row anywhere in memory and `W` is `(kdim, n)` row-major.
//!   Convolution forward and input gradient.
//! - [`pairs_fma`]: `D += sum_p X[i_p]^T · G[o_p]` over a list of row pairs, `D` `(cin, cout)`.
//!   Weight gradient.
//!
//! The AVX-512 path keeps a 4 x 64 block of `C` (16 zmm accumulators) in registers and streams
//! the 64-wide rows of `W`: 4 loads and 4 broadcasts per 16 FMAs, so the FMA units, not the
//! load ports, are the limit. Channel counts that are not multiples of 16 use masked loads and
//! stores on the last vector. CPUs with AVX2 and FMA but not AVX-512 get the same kernels on
//! 8-wide vectors (a 4 x 16 block; bitwise the same results); other CPUs a portable loop that
//! the compiler vectorises.

/// Which micro-kernels to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// AVX-512F kernels (x86-64 CPUs that report `avx512f` at run time).
    Avx512,
    /// AVX2 + FMA kernels (x86-64 CPUs that report `avx2` and `fma` but not `avx512f`); bitwise
    /// the same results as [`Isa::Avx512`].
    Avx2,
    /// Plain Rust loops, for every CPU.
    Portable,
}

impl Isa {
    /// The fastest kernels this CPU supports.
    pub fn detect() -> Self {
        [Isa::Avx512, Isa::Avx2]
            .into_iter()
            .find(|i| i.supported())
            .unwrap_or(Isa::Portable)
    }

    /// Whether this CPU can run the kernel set.
    pub fn supported(self) -> bool {
        match self {
            Isa::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }
}

/// `c[r][0..n] += sum_t a[r][t] * w[t * n + j]` for each row `r` of the group.
///
/// # Safety
/// `a.len() == c.len()` in `1..=4`; every `a[r]` is valid for `kdim` reads, every `c[r]` for
/// `n` reads and writes, `w` for `kdim * n` reads; the `c` rows are pairwise disjoint and do
/// not overlap `a` or `w`.
#[inline]
pub(crate) unsafe fn rows_fma(
    isa: Isa,
    a: &[*const f32],
    c: &[*mut f32],
    w: *const f32,
    kdim: usize,
    n: usize,
) {
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller upholds the contract; `Avx512` is only chosen when detected.
        Isa::Avx512 => unsafe { avx512::rows_fma(a, c, w, kdim, n) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above; `Avx2` is only chosen when `avx2` and `fma` are detected.
        Isa::Avx2 => unsafe { avx2::rows_fma(a, c, w, kdim, n) },
        // SAFETY: as above.
        _ => unsafe { portable_rows_fma(a, c, w, kdim, n) },
    }
}

/// The rows that [`pairs_fma`] multiplies: pairs `[i_p, o_p]` of a row `i_p` of `x` (`cin`
/// wide) and a row `o_p` of `g` (`cout` wide), both row-major.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PairRows<'a> {
    pub(crate) pairs: &'a [[u32; 2]],
    pub(crate) x: *const f32,
    pub(crate) cin: usize,
    pub(crate) g: *const f32,
    pub(crate) cout: usize,
}

/// `d[ci * cout + j] += sum_p x[i_p * cin + ci] * g[o_p * cout + j]` over the pairs of `rows`.
///
/// # Safety
/// Every `i_p` indexes a row of `x`, every `o_p` a row of `g`; `d` is valid for `cin * cout`
/// writes and does not overlap `x` or `g`.
#[inline]
pub(crate) unsafe fn pairs_fma(isa: Isa, rows: PairRows<'_>, d: *mut f32) {
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller upholds the contract; `Avx512` is only chosen when detected.
        Isa::Avx512 => unsafe { avx512::pairs_fma(rows, d) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above; `Avx2` is only chosen when `avx2` and `fma` are detected.
        Isa::Avx2 => unsafe { avx2::pairs_fma(rows, d) },
        // SAFETY: as above.
        _ => unsafe { portable_pairs_fma(rows, d) },
    }
}

unsafe fn portable_rows_fma(a: &[*const f32], c: &[*mut f32], w: *const f32, kdim: usize, n: usize) {
    // SAFETY: the caller guarantees the extents (see `rows_fma`).
    let w = unsafe { std::slice::from_raw_parts(w, kdim * n) };
    for (&ar, &cr) in a.iter().zip(c) {
        // SAFETY: as above; rows do not overlap.
        let (ar, cr) = unsafe {
            (
                std::slice::from_raw_parts(ar, kdim),
                std::slice::from_raw_parts_mut(cr, n),
            )
        };
        for (t, &av) in ar.iter().enumerate() {
            let wr = &w[t * n..][..n];
            cr.iter_mut().zip(wr).for_each(|(cv, &wv)| *cv += av * wv);
        }
    }
}

#[inline]
unsafe fn portable_pairs_fma(rows: PairRows<'_>, d: *mut f32) {
    let PairRows { x, cin, g, cout, .. } = rows;
    // SAFETY: the caller guarantees the extents (see `pairs_fma`).
    let d = unsafe { std::slice::from_raw_parts_mut(d, cin * cout) };
    for p in rows.pairs {
        // SAFETY: as above.
        let (xr, gr) = unsafe {
            (
                std::slice::from_raw_parts(x.add(p[0] as usize * cin), cin),
                std::slice::from_raw_parts(g.add(p[1] as usize * cout), cout),
            )
        };
        for (ci, &xv) in xr.iter().enumerate() {
            let dr = &mut d[ci * cout..][..cout];
            dr.iter_mut().zip(gr).for_each(|(dv, &gv)| *dv += xv * gv);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::PairRows;
    use std::arch::x86_64::*;

    const FULL: __mmask16 = 0xFFFF;

    #[inline(always)]
    fn lane_mask(v: usize, nv: usize, last: __mmask16) -> __mmask16 {
        if v + 1 == nv { last } else { FULL }
    }

    /// Splits `n` columns into 64-wide blocks and a tail of 1..=4 vectors (last one masked),
    /// calling `f(n0, vectors, last_mask)` for each.
    #[inline(always)]
    fn column_blocks(n: usize, mut f: impl FnMut(usize, usize, __mmask16)) {
        let mut n0 = 0;
        while n - n0 >= 64 {
            f(n0, 4, FULL);
            n0 += 64;
        }
        let rem = n - n0;
        if rem > 0 {
            let nv = rem.div_ceil(16);
            let tail = rem - 16 * (nv - 1);
            f(n0, nv, ((1u32 << tail) - 1) as __mmask16);
        }
    }

    #[target_feature(enable = "avx512f")]
    unsafe fn rows_block<const R: usize, const NV: usize>(
        a: &[*const f32; R],
        c: &[*mut f32; R],
        w: *const f32,
        kdim: usize,
        n: usize,
        n0: usize,
        last: __mmask16,
    ) {
        // SAFETY: extents are guaranteed by `super::rows_fma`'s contract; masked lanes are
        // neither read nor written (AVX-512 masking suppresses faults).
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); NV]; R];
            for r in 0..R {
                for v in 0..NV {
                    acc[r][v] = _mm512_maskz_loadu_ps(lane_mask(v, NV, last), c[r].add(n0 + 16 * v));
                }
            }
            let mut wp = w.add(n0);
            for t in 0..kdim {
                let mut wv = [_mm512_setzero_ps(); NV];
                for v in 0..NV {
                    wv[v] = _mm512_maskz_loadu_ps(lane_mask(v, NV, last), wp.add(16 * v));
                }
                for r in 0..R {
                    let b = _mm512_set1_ps(*a[r].add(t));
                    for v in 0..NV {
                        acc[r][v] = _mm512_fmadd_ps(b, wv[v], acc[r][v]);
                    }
                }
                wp = wp.add(n);
            }
            for r in 0..R {
                for v in 0..NV {
                    _mm512_mask_storeu_ps(c[r].add(n0 + 16 * v), lane_mask(v, NV, last), acc[r][v]);
                }
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    unsafe fn rows_r<const R: usize>(
        a: &[*const f32; R],
        c: &[*mut f32; R],
        w: *const f32,
        kdim: usize,
        n: usize,
    ) {
        column_blocks(n, |n0, nv, last| {
            // SAFETY: forwarded contract of `super::rows_fma`.
            unsafe {
                match nv {
                    1 => rows_block::<R, 1>(a, c, w, kdim, n, n0, last),
                    2 => rows_block::<R, 2>(a, c, w, kdim, n, n0, last),
                    3 => rows_block::<R, 3>(a, c, w, kdim, n, n0, last),
                    _ => rows_block::<R, 4>(a, c, w, kdim, n, n0, last),
                }
            }
        });
    }

    /// See [`super::rows_fma`].
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn rows_fma(a: &[*const f32], c: &[*mut f32], w: *const f32, kdim: usize, n: usize) {
        // SAFETY: forwarded contract; the lengths select the matching array size.
        unsafe {
            match a.len() {
                4 => rows_r::<4>(&[a[0], a[1], a[2], a[3]], &[c[0], c[1], c[2], c[3]], w, kdim, n),
                3 => rows_r::<3>(&[a[0], a[1], a[2]], &[c[0], c[1], c[2]], w, kdim, n),
                2 => rows_r::<2>(&[a[0], a[1]], &[c[0], c[1]], w, kdim, n),
                1 => rows_r::<1>(&[a[0]], &[c[0]], w, kdim, n),
                _ => unreachable!("row groups have 1 to 4 rows"),
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    unsafe fn pairs_block<const R: usize, const NV: usize>(
        rows: PairRows<'_>,
        c0: usize,
        n0: usize,
        d: *mut f32,
        last: __mmask16,
    ) {
        let PairRows {
            pairs,
            x,
            cin,
            g,
            cout,
        } = rows;
        // SAFETY: extents are guaranteed by `super::pairs_fma`'s contract.
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); NV]; R];
            for r in 0..R {
                for v in 0..NV {
                    acc[r][v] =
                        _mm512_maskz_loadu_ps(lane_mask(v, NV, last), d.add((c0 + r) * cout + n0 + 16 * v));
                }
            }
            for p in pairs {
                let xr = x.add(p[0] as usize * cin + c0);
                let gr = g.add(p[1] as usize * cout + n0);
                let mut gv = [_mm512_setzero_ps(); NV];
                for v in 0..NV {
                    gv[v] = _mm512_maskz_loadu_ps(lane_mask(v, NV, last), gr.add(16 * v));
                }
                for r in 0..R {
                    let b = _mm512_set1_ps(*xr.add(r));
                    for v in 0..NV {
                        acc[r][v] = _mm512_fmadd_ps(b, gv[v], acc[r][v]);
                    }
                }
            }
            for r in 0..R {
                for v in 0..NV {
                    _mm512_mask_storeu_ps(
                        d.add((c0 + r) * cout + n0 + 16 * v),
                        lane_mask(v, NV, last),
                        acc[r][v],
                    );
                }
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    unsafe fn pairs_r<const R: usize>(rows: PairRows<'_>, c0: usize, d: *mut f32) {
        column_blocks(rows.cout, |n0, nv, last| {
            // SAFETY: forwarded contract of `super::pairs_fma`.
            unsafe {
                match nv {
                    1 => pairs_block::<R, 1>(rows, c0, n0, d, last),
                    2 => pairs_block::<R, 2>(rows, c0, n0, d, last),
                    3 => pairs_block::<R, 3>(rows, c0, n0, d, last),
                    _ => pairs_block::<R, 4>(rows, c0, n0, d, last),
                }
            }
        });
    }

    /// See [`super::pairs_fma`].
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn pairs_fma(rows: PairRows<'_>, d: *mut f32) {
        let mut c0 = 0;
        while c0 < rows.cin {
            // SAFETY: forwarded contract; `c0 + R <= cin`.
            unsafe {
                match rows.cin - c0 {
                    1 => pairs_r::<1>(rows, c0, d),
                    2 => pairs_r::<2>(rows, c0, d),
                    3 => pairs_r::<3>(rows, c0, d),
                    _ => pairs_r::<4>(rows, c0, d),
                }
            }
            c0 += 4;
        }
    }
}

/// AVX2 + FMA kernels (x86-64 CPUs without AVX-512: most laptops and desktops, and many cloud
/// EPYCs). Columns go in 16-wide blocks (a 4 x 16 block of `C` in 8 ymm accumulators), then
/// one 8-wide block, then single columns. Every element is accumulated exactly as the AVX-512
/// kernels accumulate it (the old value, then one fused multiply-add per term in order), so
/// the two kernel sets give bitwise identical results.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::PairRows;
    use std::arch::x86_64::*;

    /// Splits `n` columns into 16-wide blocks, at most one 8-wide block, then single columns,
    /// calling `f(n0, width)` with width 16, 8 or 1.
    #[inline(always)]
    fn column_blocks(n: usize, mut f: impl FnMut(usize, usize)) {
        let mut n0 = 0;
        while n - n0 >= 16 {
            f(n0, 16);
            n0 += 16;
        }
        if n - n0 >= 8 {
            f(n0, 8);
            n0 += 8;
        }
        while n0 < n {
            f(n0, 1);
            n0 += 1;
        }
    }

    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_block<const R: usize, const NV: usize>(
        a: &[*const f32; R],
        c: &[*mut f32; R],
        w: *const f32,
        kdim: usize,
        n: usize,
        n0: usize,
    ) {
        // SAFETY: `n0 + 8 NV <= n` (see `column_blocks`); the other extents are guaranteed by
        // `super::rows_fma`'s contract.
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); NV]; R];
            for r in 0..R {
                for v in 0..NV {
                    acc[r][v] = _mm256_loadu_ps(c[r].add(n0 + 8 * v));
                }
            }
            let mut wp = w.add(n0);
            for t in 0..kdim {
                let mut wv = [_mm256_setzero_ps(); NV];
                for v in 0..NV {
                    wv[v] = _mm256_loadu_ps(wp.add(8 * v));
                }
                for r in 0..R {
                    let b = _mm256_set1_ps(*a[r].add(t));
                    for v in 0..NV {
                        acc[r][v] = _mm256_fmadd_ps(b, wv[v], acc[r][v]);
                    }
                }
                wp = wp.add(n);
            }
            for r in 0..R {
                for v in 0..NV {
                    _mm256_storeu_ps(c[r].add(n0 + 8 * v), acc[r][v]);
                }
            }
        }
    }

    /// One column `j` of every row: the scalar tail.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_column<const R: usize>(
        a: &[*const f32; R],
        c: &[*mut f32; R],
        w: *const f32,
        kdim: usize,
        n: usize,
        j: usize,
    ) {
        // SAFETY: `j < n`; the other extents are guaranteed by `super::rows_fma`'s contract.
        unsafe {
            for r in 0..R {
                let mut acc = *c[r].add(j);
                for t in 0..kdim {
                    acc = (*a[r].add(t)).mul_add(*w.add(t * n + j), acc);
                }
                *c[r].add(j) = acc;
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_r<const R: usize>(
        a: &[*const f32; R],
        c: &[*mut f32; R],
        w: *const f32,
        kdim: usize,
        n: usize,
    ) {
        column_blocks(n, |n0, width| {
            // SAFETY: forwarded contract of `super::rows_fma`.
            unsafe {
                match width {
                    16 => rows_block::<R, 2>(a, c, w, kdim, n, n0),
                    8 => rows_block::<R, 1>(a, c, w, kdim, n, n0),
                    _ => rows_column::<R>(a, c, w, kdim, n, n0),
                }
            }
        });
    }

    /// See [`super::rows_fma`].
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn rows_fma(a: &[*const f32], c: &[*mut f32], w: *const f32, kdim: usize, n: usize) {
        // SAFETY: forwarded contract; the lengths select the matching array size.
        unsafe {
            match a.len() {
                4 => rows_r::<4>(&[a[0], a[1], a[2], a[3]], &[c[0], c[1], c[2], c[3]], w, kdim, n),
                3 => rows_r::<3>(&[a[0], a[1], a[2]], &[c[0], c[1], c[2]], w, kdim, n),
                2 => rows_r::<2>(&[a[0], a[1]], &[c[0], c[1]], w, kdim, n),
                1 => rows_r::<1>(&[a[0]], &[c[0]], w, kdim, n),
                _ => unreachable!("row groups have 1 to 4 rows"),
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    unsafe fn pairs_block<const R: usize, const NV: usize>(
        rows: PairRows<'_>,
        c0: usize,
        n0: usize,
        d: *mut f32,
    ) {
        let PairRows {
            pairs,
            x,
            cin,
            g,
            cout,
        } = rows;
        // SAFETY: `c0 + R <= cin`, `n0 + 8 NV <= cout`; the other extents are guaranteed by
        // `super::pairs_fma`'s contract.
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); NV]; R];
            for r in 0..R {
                for v in 0..NV {
                    acc[r][v] = _mm256_loadu_ps(d.add((c0 + r) * cout + n0 + 8 * v));
                }
            }
            for p in pairs {
                let xr = x.add(p[0] as usize * cin + c0);
                let gr = g.add(p[1] as usize * cout + n0);
                let mut gv = [_mm256_setzero_ps(); NV];
                for v in 0..NV {
                    gv[v] = _mm256_loadu_ps(gr.add(8 * v));
                }
                for r in 0..R {
                    let b = _mm256_set1_ps(*xr.add(r));
                    for v in 0..NV {
                        acc[r][v] = _mm256_fmadd_ps(b, gv[v], acc[r][v]);
                    }
                }
            }
            for r in 0..R {
                for v in 0..NV {
                    _mm256_storeu_ps(d.add((c0 + r) * cout + n0 + 8 * v), acc[r][v]);
                }
            }
        }
    }

    /// Column `j` of rows `c0..c0 + R` of `D`: the scalar tail.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn pairs_column<const R: usize>(rows: PairRows<'_>, c0: usize, j: usize, d: *mut f32) {
        let PairRows {
            pairs,
            x,
            cin,
            g,
            cout,
        } = rows;
        // SAFETY: `c0 + R <= cin`, `j < cout`; the rest as in `pairs_block`.
        unsafe {
            let mut acc = [0.0f32; R];
            for r in 0..R {
                acc[r] = *d.add((c0 + r) * cout + j);
            }
            for p in pairs {
                let gv = *g.add(p[1] as usize * cout + j);
                let xr = x.add(p[0] as usize * cin + c0);
                for r in 0..R {
                    acc[r] = (*xr.add(r)).mul_add(gv, acc[r]);
                }
            }
            for r in 0..R {
                *d.add((c0 + r) * cout + j) = acc[r];
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    unsafe fn pairs_r<const R: usize>(rows: PairRows<'_>, c0: usize, d: *mut f32) {
        column_blocks(rows.cout, |n0, width| {
            // SAFETY: forwarded contract of `super::pairs_fma`.
            unsafe {
                match width {
                    16 => pairs_block::<R, 2>(rows, c0, n0, d),
                    8 => pairs_block::<R, 1>(rows, c0, n0, d),
                    _ => pairs_column::<R>(rows, c0, n0, d),
                }
            }
        });
    }

    /// See [`super::pairs_fma`].
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn pairs_fma(rows: PairRows<'_>, d: *mut f32) {
        let mut c0 = 0;
        while c0 < rows.cin {
            // SAFETY: forwarded contract; `c0 + R <= cin`.
            unsafe {
                match rows.cin - c0 {
                    1 => pairs_r::<1>(rows, c0, d),
                    2 => pairs_r::<2>(rows, c0, d),
                    3 => pairs_r::<3>(rows, c0, d),
                    _ => pairs_r::<4>(rows, c0, d),
                }
            }
            c0 += 4;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic values in [-1, 1) with many mantissa bits, so that a fused and an unfused
    /// multiply-add differ.
    fn values(seed: u64, len: usize) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..len)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    /// What every fused kernel computes: per element, the old value, then one fused
    /// multiply-add per term in order.
    fn rows_reference(a: &[Vec<f32>], c: &mut [Vec<f32>], w: &[f32], kdim: usize, n: usize) {
        for (ar, cr) in a.iter().zip(c) {
            for (j, cv) in cr.iter_mut().enumerate() {
                for t in 0..kdim {
                    *cv = ar[t].mul_add(w[t * n + j], *cv);
                }
            }
        }
    }

    fn fused_isas() -> Vec<Isa> {
        [Isa::Avx512, Isa::Avx2]
            .into_iter()
            .filter(|i| i.supported())
            .collect()
    }

    #[test]
    fn fused_kernels_equal_the_fused_reference_bitwise() {
        let isas = fused_isas();
        if isas.is_empty() {
            eprintln!("no fused kernel set on this CPU; nothing to compare");
            return;
        }
        for isa in isas {
            for (kdim, n) in [
                (1, 1),
                (3, 5),
                (8, 8),
                (16, 20),
                (17, 33),
                (27, 64),
                (70, 19),
                (5, 23),
            ] {
                for rows in 1..=4 {
                    let a: Vec<Vec<f32>> = (0..rows).map(|r| values(r as u64 + 1, kdim)).collect();
                    let w = values(99, kdim * n);
                    let start: Vec<Vec<f32>> = (0..rows).map(|r| values(50 + r as u64, n)).collect();
                    let mut want = start.clone();
                    rows_reference(&a, &mut want, &w, kdim, n);
                    let mut got = start.clone();
                    let ap: Vec<*const f32> = a.iter().map(|r| r.as_ptr()).collect();
                    let cp: Vec<*mut f32> = got.iter_mut().map(|r| r.as_mut_ptr()).collect();
                    // SAFETY: every row has its length; rows are separate allocations.
                    unsafe { rows_fma(isa, &ap, &cp, w.as_ptr(), kdim, n) };
                    assert_eq!(got, want, "{isa:?} rows_fma k{kdim} n{n} rows {rows}");
                }
                // The weight-gradient kernel: D (kdim x n) += sum_p X[i_p]^T G[o_p].
                let (cin, cout, xs, gs) = (kdim, n, 7, 5);
                let x = values(7, xs * cin);
                let g = values(8, gs * cout);
                let pairs: Vec<[u32; 2]> = (0..23u32)
                    .map(|p| [(p * 3) % xs as u32, (p * 5) % gs as u32])
                    .collect();
                let start = values(9, cin * cout);
                let mut want = start.clone();
                for p in &pairs {
                    for ci in 0..cin {
                        for j in 0..cout {
                            let (xv, gv) = (x[p[0] as usize * cin + ci], g[p[1] as usize * cout + j]);
                            want[ci * cout + j] = xv.mul_add(gv, want[ci * cout + j]);
                        }
                    }
                }
                let mut got = start.clone();
                let rows = PairRows {
                    pairs: &pairs,
                    x: x.as_ptr(),
                    cin,
                    g: g.as_ptr(),
                    cout,
                };
                // SAFETY: every pair indexes rows of `x` and `g`; `got` holds cin * cout.
                unsafe { pairs_fma(isa, rows, got.as_mut_ptr()) };
                assert_eq!(got, want, "{isa:?} pairs_fma cin{cin} cout{cout}");
            }
        }
    }
}
