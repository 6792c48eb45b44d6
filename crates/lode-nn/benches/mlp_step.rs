//! `mlp_step/reference_32k`: one training step of the generative MLP alone at the reference
//! size (the reference code's `opt.yaml`): 32,000 points (16,000 on-surface), input 319 = embedding 256 + PE 63,
//! four sine layers of 256, f32 on the CPU. The step is forward, grad_x f (explicit reverse
//! pass), the four SDF losses, their gradients (with respect to the parameters and to the
//! embedding, a variable as in the PyTorch peer), gradient clipping at 1.0 and Adam:
//! `reference_32k` by the fused step training runs ([`sdf_backward`]), `reference_32k_graph`
//! by one candle graph and `backward()`.
//!
//! With `LODE_MLP_PROFILE=1` it first prints the time of each phase (median of 5 steps).

use candle_core::{DType, Device, Result, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use lode_nn::{
    Adam, AdamConfig, InputGradMode, Mlp, MlpConfig, MlpKernel, SdfLossWeights, clip_grad_norm, sdf_backward,
    sdf_backward_chunked, sdf_losses,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

const N: usize = 32_000;

struct Inputs {
    e: Tensor,
    x: Tensor,
    normals: Tensor,
    on: Tensor,
}

fn inputs() -> Result<Inputs> {
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut u =
        |n: usize, lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(lo..hi)).collect() };
    // Embeddings are L2-normalised rows like V_se; points in the grid's normalised box.
    let e = Tensor::from_vec(u(N * 256, -1.0, 1.0), (N, 256), &dev)?;
    let e = e.broadcast_div(&e.sqr()?.sum_keepdim(1)?.sqrt()?)?;
    // A variable, as the encoder's output is in training (and in the PyTorch peer): every
    // path computes dL/de.
    let e = candle_core::Var::from_tensor(&e)?.as_tensor().clone();
    let mut x = u(N * 3, -1.0, 1.0);
    for p in x.chunks_exact_mut(3) {
        p[2] = -1.0 + 0.125 * (p[2] + 1.0); // z in [-1, -0.75)
    }
    let x = Tensor::from_vec(x, (N, 3), &dev)?;
    let nr = Tensor::from_vec(u(N * 3, -1.0, 1.0), (N, 3), &dev)?;
    let normals = nr.broadcast_div(&nr.sqr()?.sum_keepdim(1)?.sqrt()?)?;
    let on: Vec<f32> = (0..N).map(|i| (i < N / 2) as u8 as f32).collect();
    let on = Tensor::from_vec(on, N, &dev)?;
    Ok(Inputs { e, x, normals, on })
}

/// How a step computes the losses' gradients.
#[derive(Clone, Copy, Debug)]
enum Path {
    /// [`sdf_backward`]: the fused engine on the CPU (what training runs).
    Engine,
    /// One candle graph over the batch and `backward()`.
    Graph,
    /// [`sdf_backward_chunked`] with chunks of this many points.
    Chunked(usize),
}

struct Step {
    mlp: Mlp,
    adam: Adam,
    weights: SdfLossWeights,
    path: Path,
}

impl Step {
    fn new(kernel: MlpKernel, path: Path) -> Result<Self> {
        let mlp = Mlp::new(MlpConfig::default(), 0, DType::F32, &Device::Cpu)?.with_kernel(kernel);
        let adam = Adam::new(mlp.vars(), &AdamConfig::default())?;
        Ok(Self {
            mlp,
            adam,
            weights: SdfLossWeights::default(),
            path,
        })
    }

    /// One step; returns the phase times (forward + grad_x, losses, backward, clip + Adam).
    fn run(&mut self, b: &Inputs) -> Result<[f64; 4]> {
        let chunked = match self.path {
            Path::Graph => None,
            Path::Engine => Some(None),
            Path::Chunked(chunk) => Some(Some(chunk)),
        };
        if let Some(chunk) = chunked {
            let t0 = Instant::now();
            let (m, w) = (&self.mlp, &self.weights);
            let mut r = match chunk {
                None => sdf_backward(m, Some(&b.e), &b.x, &b.normals, &b.on, w)?,
                Some(c) => sdf_backward_chunked(m, Some(&b.e), &b.x, &b.normals, &b.on, w, c)?,
            };
            let t1 = Instant::now();
            clip_grad_norm(&mut r.grads, &self.mlp.vars(), 1.0)?;
            self.adam.step(&r.grads)?;
            let t2 = Instant::now();
            let s = |a: Instant, b: Instant| (b - a).as_secs_f64();
            return Ok([0.0, 0.0, s(t0, t1), s(t1, t2)]);
        }
        let t0 = Instant::now();
        let out = self
            .mlp
            .forward_with_input_grad(Some(&b.e), &b.x, InputGradMode::Reference)?;
        let t1 = Instant::now();
        let losses = sdf_losses(&out.f, &out.grad_x, &b.normals, &b.on, &self.weights)?;
        let t2 = Instant::now();
        let mut grads = losses.total.backward()?;
        let t3 = Instant::now();
        clip_grad_norm(&mut grads, &self.mlp.vars(), 1.0)?;
        self.adam.step(&grads)?;
        let t4 = Instant::now();
        let s = |a: Instant, b: Instant| (b - a).as_secs_f64();
        Ok([s(t0, t1), s(t1, t2), s(t2, t3), s(t3, t4)])
    }
}

/// (CPU seconds user + system, minor page faults) of this process so far, from /proc (Linux).
fn cpu_and_faults() -> (f64, f64) {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let num = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // After the command name: state is field 0, minflt 7, utime 11, stime 12 (clock ticks).
    ((num(11) + num(12)) / 100.0, num(7))
}

/// Median seconds of `f` over 5 runs (after one warm-up).
fn time(mut f: impl FnMut() -> Result<Tensor>) -> Result<f64> {
    f()?;
    let mut t: Vec<f64> = (0..5)
        .map(|_| {
            let t0 = Instant::now();
            f().map(|_| t0.elapsed().as_secs_f64())
        })
        .collect::<Result<_>>()?;
    t.sort_by(f64::total_cmp);
    Ok(t[2])
}

fn profile(b: &Inputs) -> Result<()> {
    let dev = Device::Cpu;
    let h = Tensor::randn(0f32, 1.0, (N, 256), &dev)?;
    let w = Tensor::randn(0f32, 1.0, (256, 256), &dev)?;
    let gflop = 2.0 * N as f64 * 256.0 * 256.0 / 1e9;
    let t = time(|| h.matmul(&w.t()?))?;
    println!(
        "matmul (N,256)x(256,256)^T: {:.1} ms, {:.0} GFLOP/s",
        t * 1e3,
        gflop / t
    );
    let t = time(|| h.matmul(&w))?;
    println!(
        "matmul (N,256)x(256,256): {:.1} ms, {:.0} GFLOP/s",
        t * 1e3,
        gflop / t
    );
    let t = time(|| h.t()?.matmul(&h))?;
    println!(
        "matmul (256,N)x(N,256): {:.1} ms, {:.0} GFLOP/s",
        t * 1e3,
        gflop / t
    );
    println!("elementwise on (N,256) f32:");
    println!("  sin {:.1} ms", time(|| h.sin())? * 1e3);
    println!("  mul {:.1} ms", time(|| h.mul(&h))? * 1e3);
    println!("  affine {:.1} ms", time(|| h.affine(2.0, 1.0))? * 1e3);
    println!("  zeros_like {:.1} ms", time(|| h.zeros_like())? * 1e3);
    // Inference: the graph's forward against the tiled predict, at the reference size and
    // at the shipped CPU model's (3 x 64, embedding 16), 65,536 points.
    for (name, config) in [
        ("reference", MlpConfig::default()),
        (
            "cpu_small",
            MlpConfig {
                embed_dim: 16,
                width: 64,
                hidden_layers: 3,
                ..MlpConfig::default()
            },
        ),
    ] {
        let mlp = Mlp::new(config.clone(), 0, DType::F32, &dev)?;
        let input = Tensor::randn(0f32, 1.0, (65_536, config.in_dim()), &dev)?;
        let forward = time(|| mlp.forward(&input))?;
        let predict = time(|| mlp.predict(&input))?;
        println!(
            "inference {name}, 65,536 points: forward {:.1} ms, predict {:.1} ms",
            forward * 1e3,
            predict * 1e3
        );
    }
    for (kernel, path) in [
        (MlpKernel::Plain, Path::Graph),
        (MlpKernel::Fused, Path::Graph),
        (MlpKernel::Fused, Path::Chunked(8000)),
        (MlpKernel::Fused, Path::Engine),
    ] {
        let mut step = Step::new(kernel, path)?;
        step.run(b)?;
        let (c0, f0) = cpu_and_faults();
        let mut runs: Vec<[f64; 4]> = (0..5).map(|_| step.run(b)).collect::<Result<_>>()?;
        let (c1, f1) = cpu_and_faults();
        println!(
            "  CPU {:.2} s per step, {:.0} minor page faults per step",
            (c1 - c0) / 5.0,
            (f1 - f0) / 5.0
        );
        runs.sort_by(|a, b| a.iter().sum::<f64>().total_cmp(&b.iter().sum::<f64>()));
        let m = runs[2];
        println!(
            "{kernel:?} {path:?}: forward+grad_x {:.3} s, losses {:.3} s, backward {:.3} s, clip+adam {:.3} s, total {:.3} s",
            m[0],
            m[1],
            m[2],
            m[3],
            m.iter().sum::<f64>()
        );
    }
    Ok(())
}

fn bench(c: &mut Criterion) {
    let b = inputs().unwrap();
    match std::env::var("LODE_MLP_PROFILE").as_deref() {
        Ok("1") => profile(&b).unwrap(),
        // Only steps of the benchmarked configuration, for `perf record`.
        Ok("steps") => {
            let mut step = Step::new(MlpKernel::Auto, Path::Engine).unwrap();
            for _ in 0..8 {
                step.run(&b).unwrap();
            }
            return;
        }
        _ => {}
    }
    let mut group = c.benchmark_group("mlp_step");
    group.sample_size(10);
    // The step training runs (the fused engine), then the candle graph it replaced.
    for (name, path) in [
        ("reference_32k", Path::Engine),
        ("reference_32k_graph", Path::Graph),
    ] {
        let mut step = Step::new(MlpKernel::Auto, path).unwrap();
        group.bench_function(name, |bench| bench.iter(|| step.run(&b).unwrap()));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
