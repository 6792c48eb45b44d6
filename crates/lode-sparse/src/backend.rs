//! The kernel entry points behind a backend seam, and the CPU backend.
//!
//! Callers (the candle layers in `lode-nn`, or any other framework) talk to [`Backend`]; a
//! CUDA implementation can implement the same trait later (with device-resident copies of the
//! kernel map's tables) without touching them. Maps are built on the CPU either way.

use std::fmt;
use std::sync::OnceLock;

use rayon::prelude::*;

use crate::error::{Result, check_len};
use crate::gemm::{self, Isa, PairRows};
use crate::map::{KernelMap, NONE, PairLists, Table};

/// Most output rows per rayon task in the forward and input-gradient kernels: 512 rows of 64
/// channels are 128 KiB, which stays in L2 while the 27 offsets accumulate into it, and give
/// about 85 pairs per offset on the KITTI 0.05 m scan (so few partial 4-row groups). Measured
/// 1.2-1.4x faster than 128 rows at C = 64 (one thread, 2-core box).
const OUT_CHUNK_ROWS: usize = 512;
/// Fewest output rows per task.
const MIN_CHUNK_ROWS: usize = 32;
/// Pairs per weight-gradient task. Fixed (not derived from the thread count) so that the
/// reduction order, and hence the result, is the same on any number of threads.
const WGRAD_SEGMENT_PAIRS: usize = 16 * 1024;
/// Pairs per register pass of the weight-gradient kernel (their rows stay in L1/L2 while every
/// 4 x 64 block of the weight gradient streams over them).
const WGRAD_SUB_PAIRS: usize = 64;

/// Gradients of a convolution.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvGrads {
    /// `(N_in, C_in)` gradient with respect to the input features.
    pub input: Vec<f32>,
    /// `(K, C_in, C_out)` gradient with respect to the weights.
    pub weights: Vec<f32>,
}

/// What a convolution reads: the kernel map, the input features `(N_in, C_in)` and the
/// weights `(K, C_in, C_out)` (offset-major, `K = map.kernel_volume()`), row-major `f32`.
#[derive(Debug, Clone, Copy)]
pub struct ConvOperands<'a> {
    /// The kernel map.
    pub map: &'a KernelMap,
    /// `(N_in, C_in)` input features.
    pub input: &'a [f32],
    /// `(K, C_in, C_out)` weights.
    pub weights: &'a [f32],
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
}

impl<'a> ConvOperands<'a> {
    /// The operands from their parts.
    pub fn new(map: &'a KernelMap, input: &'a [f32], weights: &'a [f32], cin: usize, cout: usize) -> Self {
        Self {
            map,
            input,
            weights,
            cin,
            cout,
        }
    }

    /// Checks the lengths of the features and the weights against the map and the channels.
    fn check(&self) -> Result<()> {
        self.map
            .check_features(self.input, self.weights, self.cin, self.cout)
    }
}

/// Where [`Backend::conv_backward`] writes the gradients (overwritten): `None` for a gradient
/// that is not needed.
#[derive(Debug, Default)]
pub struct ConvGradsMut<'a> {
    /// `(N_in, C_in)` gradient with respect to the input features.
    pub input: Option<&'a mut [f32]>,
    /// `(K, C_in, C_out)` gradient with respect to the weights.
    pub weights: Option<&'a mut [f32]>,
}

/// Sparse convolution kernels over a [`KernelMap`].
///
/// Layouts, all row-major `f32`: those of [`ConvOperands`], and output features
/// `(N_out, C_out)`. The forward is `out[o] = sum over pairs (i, o, k) of in[i] · W[k]`.
pub trait Backend: Send + Sync + fmt::Debug {
    /// A short name for logs ("cpu-avx512", "cpu-portable", ...).
    fn name(&self) -> &'static str;

    /// Writes the convolution of `conv.input` into `output` (overwritten).
    fn conv_forward(&self, conv: ConvOperands<'_>, output: &mut [f32]) -> Result<()>;

    /// Writes the gradients with respect to the input features and/or the weights for the
    /// output gradient `grad_output` `(N_out, C_out)`.
    fn conv_backward(
        &self,
        conv: ConvOperands<'_>,
        grad_output: &[f32],
        grads: ConvGradsMut<'_>,
    ) -> Result<()>;
}

/// The multithreaded CPU backend: gather-GEMM-scatter with indirect-row micro-kernels on the
/// rayon thread pool that is current when it is called.
///
/// Determinism: every output element is accumulated in a fixed order (offsets in kernel order,
/// channels in order, weight-gradient segments of a fixed size reduced in order), so results are
/// bitwise identical run to run and for any number of threads, and between [`Isa::Avx512`] and
/// [`Isa::Avx2`] (one fused multiply-add per term, in the same order). They differ (by
/// rounding) from [`Isa::Portable`], which multiplies and adds separately.
#[derive(Debug, Clone, Copy)]
pub struct CpuBackend {
    isa: Isa,
}

impl Default for CpuBackend {
    fn default() -> Self {
        Self::new()
    }
}

impl CpuBackend {
    /// The backend with the fastest kernels this CPU supports, or those `LODE_SPARSE_ISA`
    /// names (`avx512`, `avx2` or `portable`; one this CPU lacks, or another word, is ignored
    /// with a warning): to reproduce, on one CPU, the roundings of another.
    pub fn new() -> Self {
        static ISA: OnceLock<Isa> = OnceLock::new();
        Self {
            isa: *ISA.get_or_init(|| {
                let best = Isa::detect();
                let Ok(asked) = std::env::var("LODE_SPARSE_ISA") else {
                    return best;
                };
                let isa = match asked.as_str() {
                    "avx512" => Some(Isa::Avx512),
                    "avx2" => Some(Isa::Avx2),
                    "portable" => Some(Isa::Portable),
                    _ => None,
                };
                match isa {
                    Some(i) if i.supported() => i,
                    _ => {
                        eprintln!(
                            "warning: LODE_SPARSE_ISA={asked:?} is not a kernel set this CPU runs (avx512, avx2, portable); using {best:?}"
                        );
                        best
                    }
                }
            }),
        }
    }

    /// The backend with a given kernel set (falls back to portable when the CPU lacks it).
    pub fn with_isa(isa: Isa) -> Self {
        Self {
            isa: if isa.supported() { isa } else { Isa::Portable },
        }
    }

    /// The kernel set in use.
    pub fn isa(&self) -> Isa {
        self.isa
    }
}

impl Backend for CpuBackend {
    fn name(&self) -> &'static str {
        match self.isa {
            Isa::Avx512 => "cpu-avx512",
            Isa::Avx2 => "cpu-avx2",
            Isa::Portable => "cpu-portable",
        }
    }

    fn conv_forward(&self, conv: ConvOperands<'_>, output: &mut [f32]) -> Result<()> {
        let ConvOperands { map, cin, cout, .. } = conv;
        conv.check()?;
        check_len(
            "convolution output (N_out x C_out)",
            map.out_len() * cout,
            output.len(),
        )?;
        indexed_gemm(
            self.isa,
            map.out_table(),
            conv.input,
            cin,
            conv.weights,
            cout,
            output,
        );
        Ok(())
    }

    fn conv_backward(
        &self,
        conv: ConvOperands<'_>,
        grad_output: &[f32],
        grads: ConvGradsMut<'_>,
    ) -> Result<()> {
        let ConvOperands {
            map,
            input,
            weights,
            cin,
            cout,
        } = conv;
        let ConvGradsMut {
            input: grad_input,
            weights: grad_weights,
        } = grads;
        conv.check()?;
        check_len(
            "convolution output gradient (N_out x C_out)",
            map.out_len() * cout,
            grad_output.len(),
        )?;
        if let Some(gi) = &grad_input {
            check_len(
                "convolution input gradient (N_in x C_in)",
                map.in_len() * cin,
                gi.len(),
            )?;
        }
        if let Some(gw) = &grad_weights {
            check_len(
                "convolution weight gradient (K x C_in x C_out)",
                weights.len(),
                gw.len(),
            )?;
        }
        if let Some(gi) = grad_input {
            // grad_in[i] = sum over pairs (i, o, k) of grad_out[o] · W[k]^T.
            let k = map.kernel_volume();
            let mut wt = vec![0.0f32; weights.len()];
            for kk in 0..k {
                let src = &weights[kk * cin * cout..][..cin * cout];
                let dst = &mut wt[kk * cin * cout..][..cin * cout];
                for ci in 0..cin {
                    for co in 0..cout {
                        dst[co * cin + ci] = src[ci * cout + co];
                    }
                }
            }
            indexed_gemm(self.isa, map.in_table(), grad_output, cout, &wt, cin, gi);
        }
        if let Some(gw) = grad_weights {
            // grad_W[k] = sum over pairs (i, o, k) of in[i]^T · grad_out[o].
            weight_grad(self.isa, map.pair_lists(), input, cin, grad_output, cout, gw);
        }
        Ok(())
    }
}

/// `dst[r] = sum_k src[table(r, k)] · w[k]` with `src` `(_, kdim)`, `w` `(K, kdim, n)`, `dst`
/// `(rows, n)`.
///
/// Output-stationary: each task owns a chunk of output rows, buckets the chunk's pairs by
/// offset in one branchless pass over its table rows, then runs the micro-kernel offset by
/// offset on groups of 4 rows. Every output row accumulates its offsets in kernel order and
/// its channels in order whatever the chunking, so the result does not depend on the chunk
/// size or the number of threads.
fn indexed_gemm(isa: Isa, table: Table<'_>, src: &[f32], kdim: usize, w: &[f32], n: usize, dst: &mut [f32]) {
    if n == 0 {
        return;
    }
    let k = table.k;
    let rows_total = table.rows();
    debug_assert_eq!(rows_total * n, dst.len());
    // Large chunks fill the 4-row groups of every offset (partial groups waste FMAs); small sets
    // still get a few chunks per thread.
    let chunk_rows = (rows_total / (4 * rayon::current_num_threads())).clamp(MIN_CHUNK_ROWS, OUT_CHUNK_ROWS);
    dst.par_chunks_mut(chunk_rows * n).enumerate().for_each_init(
        || (vec![[0u32; 2]; k * chunk_rows], vec![0usize; k]),
        |(buckets, counts), (ci, chunk)| {
            chunk.fill(0.0);
            if kdim == 0 {
                return;
            }
            let r0 = ci * chunk_rows;
            let rows = chunk.len() / n;
            counts.iter_mut().for_each(|c| *c = 0);
            for r in 0..rows {
                let raw = &table.data[(r0 + r) * k..][..k];
                for (j, &s) in raw.iter().enumerate() {
                    let kk = if table.mirrored { k - 1 - j } else { j };
                    // Branchless: always write, advance only for a real pair.
                    buckets[kk * chunk_rows + counts[kk]] = [s, r as u32];
                    counts[kk] += (s != NONE) as usize;
                }
            }
            let base = chunk.as_mut_ptr();
            for kk in 0..k {
                let pairs = &buckets[kk * chunk_rows..][..counts[kk]];
                let wk = w[kk * kdim * n..][..kdim * n].as_ptr();
                for group in pairs.chunks(4) {
                    let mut a = [std::ptr::null::<f32>(); 4];
                    let mut c = [std::ptr::null_mut::<f32>(); 4];
                    for (j, p) in group.iter().enumerate() {
                        a[j] = src[p[0] as usize * kdim..][..kdim].as_ptr();
                        // SAFETY: `p[1] < rows`, so the row lies inside `chunk`.
                        c[j] = unsafe { base.add(p[1] as usize * n) };
                    }
                    let g = group.len();
                    // SAFETY: `a` rows are in `src` (bounds-checked above), `c` rows are
                    // distinct rows of `chunk` (an output row has at most one input per
                    // offset), `wk` holds `kdim * n` weights.
                    unsafe { gemm::rows_fma(isa, &a[..g], &c[..g], wk, kdim, n) };
                }
            }
        },
    );
}

fn weight_grad(isa: Isa, pl: &PairLists, x: &[f32], cin: usize, g: &[f32], cout: usize, gw: &mut [f32]) {
    let block = cin * cout;
    if block == 0 {
        return;
    }
    let k = pl.starts.len() - 1;
    // Tasks of at most WGRAD_SEGMENT_PAIRS pairs of one offset; every offset has at least one.
    let mut tasks: Vec<(usize, usize, usize)> = Vec::new();
    for kk in 0..k {
        let (mut a, e) = (pl.starts[kk], pl.starts[kk + 1]);
        loop {
            let b = (a + WGRAD_SEGMENT_PAIRS).min(e);
            tasks.push((kk, a, b));
            a = b;
            if a >= e {
                break;
            }
        }
    }
    let mut partial = vec![0.0f32; tasks.len() * block];
    partial
        .par_chunks_mut(block)
        .zip(tasks.par_iter())
        .for_each(|(buf, &(_, a, b))| {
            for sub in pl.pairs[a..b].chunks(WGRAD_SUB_PAIRS) {
                let rows = PairRows {
                    pairs: sub,
                    x: x.as_ptr(),
                    cin,
                    g: g.as_ptr(),
                    cout,
                };
                // SAFETY: pair rows come from the map, whose lengths `check_features` and the
                // gradient check matched against `x` and `g`; `buf` holds `cin * cout` values.
                unsafe { gemm::pairs_fma(isa, rows, buf.as_mut_ptr()) };
            }
        });
    gw.par_chunks_mut(block).enumerate().for_each(|(kk, out)| {
        out.fill(0.0);
        for (t, _) in tasks.iter().enumerate().filter(|(_, t)| t.0 == kk) {
            out.iter_mut()
                .zip(&partial[t * block..][..block])
                .for_each(|(o, p)| *o += p);
        }
    });
}

/// Convolution forward on the default [`CpuBackend`]: `(N_out, C_out)` output features.
pub fn conv_forward(
    map: &KernelMap,
    input: &[f32],
    weights: &[f32],
    cin: usize,
    cout: usize,
) -> Result<Vec<f32>> {
    let mut out = vec![0.0f32; map.out_len() * cout];
    CpuBackend::new().conv_forward(ConvOperands::new(map, input, weights, cin, cout), &mut out)?;
    Ok(out)
}

/// Convolution backward on the default [`CpuBackend`]: both gradients.
pub fn conv_backward(
    map: &KernelMap,
    input: &[f32],
    weights: &[f32],
    grad_output: &[f32],
    cin: usize,
    cout: usize,
) -> Result<ConvGrads> {
    let mut gi = vec![0.0f32; map.in_len() * cin];
    let mut gw = vec![0.0f32; weights.len()];
    let grads = ConvGradsMut {
        input: Some(&mut gi),
        weights: Some(&mut gw),
    };
    let conv = ConvOperands::new(map, input, weights, cin, cout);
    CpuBackend::new().conv_backward(conv, grad_output, grads)?;
    Ok(ConvGrads {
        input: gi,
        weights: gw,
    })
}
