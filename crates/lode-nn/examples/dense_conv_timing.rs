//! Times the two ways of running extension A's dense 3D convolutions on the CPU (for
//! docs/RESULTS.md): `lode-sparse` on a coordinate set of every voxel (the path the model
//! uses, its kernel maps built once and kept), against a dense path made of candle's conv2d
//! (a 3x3x3 convolution as three 3x3 convolutions over the x-y planes, one per z tap, z in
//! the batch axis). Forward and backward of one convolution at the decoder's sizes:
//! `cargo run --release -p lode-nn --example dense_conv_timing [reference|cpu]`.

use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use lode_nn::{SparseTensor, full_set, sparse_conv};
use lode_sparse::KernelMapCache;

/// Mean seconds of a call: one warm-up and three timed calls, or one call alone when it is
/// slow (over 5 s, as candle's conv2d backward at full resolution).
fn time<T>(f: impl FnMut() -> T) -> f64 {
    let mut f = f;
    let t = Instant::now();
    let _ = f();
    let first = t.elapsed().as_secs_f64();
    if first > 5.0 {
        return first;
    }
    let reps = 3;
    let t = Instant::now();
    for _ in 0..reps {
        let _ = f();
    }
    t.elapsed().as_secs_f64() / reps as f64
}

/// The dense path: `x` `(C, X, Y, Z)`, weights `(27, C_in, C_out)` in kernel order -> the
/// 3x3x3 convolution with dilation `d` and zero padding `d`, channels last `(X, Y, Z, C_out)`.
fn conv3d_by_conv2d(x: &Tensor, w: &Tensor, d: usize) -> candle_core::Result<Tensor> {
    let (c, nx, ny, nz) = x.dims4()?;
    let (_, _, cout) = w.dims3()?;
    // (Z, C, X, Y): the z slices are the batch of conv2d; padded by d in z.
    let xz = x.permute((3, 0, 1, 2))?.contiguous()?;
    let pad = Tensor::zeros((d, c, nx, ny), x.dtype(), x.device())?;
    let xz = Tensor::cat(&[&pad, &xz, &pad], 0)?;
    // Kernel order k = (ix 3 + iy) 3 + iz; conv2d wants (C_out, C_in, 3, 3) per z tap.
    let w5 = w.reshape((3, 3, 3, c, cout))?;
    let mut out: Option<Tensor> = None;
    for iz in 0..3 {
        let wk = w5
            .narrow(2, iz, 1)?
            .squeeze(2)?
            .permute((3, 2, 0, 1))?
            .contiguous()?;
        let slab = xz.narrow(0, iz * d, nz)?;
        let y = slab.conv2d(&wk, d, 1, d, 1)?;
        out = Some(match out {
            None => y,
            Some(o) => (o + y)?,
        });
    }
    // (Z, C_out, X, Y) -> (X, Y, Z, C_out), the rows of the model's layout.
    out.expect("three taps").permute((2, 3, 0, 1))?.contiguous()
}

fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let reference = std::env::args().nth(1).as_deref() != Some("cpu");
    // (grid, C_in, C_out, dilation): the first full-resolution convolution, and a dilated one
    // of the half-resolution block.
    let cases: Vec<([usize; 3], usize, usize, usize)> = if reference {
        vec![
            ([256, 256, 32], 20, 16, 1),
            ([128, 128, 16], 32, 32, 1),
            ([128, 128, 16], 32, 32, 8),
        ]
    } else {
        vec![
            ([256, 256, 32], 20, 4, 1),
            ([128, 128, 16], 8, 8, 1),
            ([128, 128, 16], 8, 8, 8),
        ]
    };
    println!("| grid | C_in -> C_out | dilation | path | map build s | forward s | forward + backward s |");
    println!("|---|---|---|---|---|---|---|");
    for (dims, cin, cout, d) in cases {
        let n: usize = dims.iter().product();
        let set = Arc::new(full_set(1, dims)?);
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (n, cin), &dev)?)?;
        let w = Var::from_tensor(&(Tensor::randn(0f32, 1.0, (27, cin, cout), &dev)? * 0.1)?)?;
        let cache = KernelMapCache::new();
        let t = Instant::now();
        let map = cache
            .submanifold_dilated(&set, 3, d)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let build = t.elapsed().as_secs_f64();
        let st = SparseTensor::new(set.clone(), x.as_tensor().clone())?;
        let fwd = time(|| sparse_conv(&map, &st.features, w.as_tensor()).unwrap());
        let both = time(|| {
            let y = sparse_conv(&map, &st.features, w.as_tensor()).unwrap();
            y.sum_all().unwrap().backward().unwrap()
        });
        println!(
            "| {dims:?} | {cin} -> {cout} | {d} | lode-sparse, full set | {build:.2} | {fwd:.3} | {both:.3} |"
        );
        // The same convolution on the dense (C, X, Y, Z) layout (the layout change included,
        // as the decoder would need it around every candle conv2d).
        let dense = |x: &Tensor| -> Tensor {
            let xd = x.t().unwrap().reshape((cin, dims[0], dims[1], dims[2])).unwrap();
            conv3d_by_conv2d(&xd, w.as_tensor(), d).unwrap()
        };
        // Same result first (a wrong dense path would make the timing meaningless).
        let a = sparse_conv(&map, &st.features, w.as_tensor())?;
        let b = dense(x.as_tensor()).reshape((n, cout))?;
        let diff = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(diff < 1e-3, "dense path differs by {diff}");
        let fwd = time(|| dense(x.as_tensor()));
        // Its backward takes minutes where the forward takes seconds (96 s at 20 -> 4 on the
        // full grid): measured only below that.
        let both = if fwd < 3.0 {
            format!(
                "{:.3}",
                time(|| dense(x.as_tensor()).sum_all().unwrap().backward().unwrap())
            )
        } else {
            "not measured (minutes)".into()
        };
        println!("| {dims:?} | {cin} -> {cout} | {d} | candle conv2d x 3 | - | {fwd:.3} | {both} |");
        if cin == 20 {
            // The decoder's first convolution reads the segmentation's scores, zero except at
            // the input voxels (2 % of the grid here, as a scan's): the same convolution from
            // those voxels onto the full set costs their pairs only.
            let input: Vec<[i32; 4]> = set
                .iter()
                .enumerate()
                .filter(|(i, _)| i % 50 == 0)
                .map(|(_, c)| c)
                .collect();
            let input = Arc::new(
                lode_sparse::CoordSet::new(&input, 1).map_err(|e| candle_core::Error::Msg(e.to_string()))?,
            );
            let xs = Var::from_tensor(&Tensor::randn(0f32, 1.0, (input.len(), cin), &dev)?)?;
            let t = Instant::now();
            let map = cache
                .onto(&input, &set, 3)
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            let build = t.elapsed().as_secs_f64();
            let fwd = time(|| sparse_conv(&map, xs.as_tensor(), w.as_tensor()).unwrap());
            let both = time(|| {
                let y = sparse_conv(&map, xs.as_tensor(), w.as_tensor()).unwrap();
                y.sum_all().unwrap().backward().unwrap()
            });
            println!(
                "| {dims:?} | {cin} -> {cout} | {d} | lode-sparse, 2 % input onto the full set | {build:.2} | {fwd:.3} | {both:.3} |"
            );
        }
    }
    Ok(())
}
