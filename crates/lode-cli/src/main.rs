//! The `lode` command-line tool: a thin layer of argument parsing and printing over the
//! library crates. Each subcommand lives in its own module.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod calibrate;
mod compare;
mod complete;
mod curves;
mod demo;
mod eval;
mod fit;
mod inspect;
mod output;
mod plot;
mod render;
mod score;
mod synth;
mod train;
mod voxelize;

/// LODE-rs: locally conditioned Eikonal implicit scene completion from sparse LiDAR.
#[derive(Debug, Parser)]
#[command(name = "lode", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Show what a scan, label file, voxel file, sequence or dataset directory holds.
    Inspect(inspect::Args),
    /// Score prediction files with the official SemanticKITTI completion metric; with
    /// `--baseline`, compare two sets of predictions by a paired bootstrap over frames.
    Score(score::Args),
    /// Write a synthetic SemanticKITTI dataset: procedural streets, a simulated HDL-64E,
    /// completion ground truth made like SemanticKITTI's.
    Synth(synth::Args),
    /// SemanticKITTI's completion ground truth (`voxels/*.bin|label|invalid|occluded`) from a
    /// labelled sequence: an exact port of the original voxelizer, multithreaded.
    Voxelize(voxelize::Args),
    /// Train LODE on a dataset with a configuration file (checkpoints, metrics, --resume).
    Train(train::Args),
    /// Evaluate a checkpoint with the official protocol, one IoU per threshold.
    Eval(eval::Args),
    /// Choose per-class label biases for an extension-B checkpoint on a calibration split
    /// (maximising its mIoU) and write them into the checkpoint. Not part of the paper.
    Calibrate(calibrate::Args),
    /// Fit a per-scene Eikonal baseline (SIREN, Fourier Features, BACON, DiGS) to one scan:
    /// the predicted volume, a mesh, a picture and, with ground truth, the scores.
    Fit(fit::Args),
    /// Complete one scan: the predicted volume, a mesh and bird's-eye pictures.
    Complete(complete::Args),
    /// Several `lode eval --json` results side by side: a Markdown table and one
    /// IoU-versus-threshold chart (the paper's Table I and its figure).
    Compare(compare::Args),
    /// Several training runs side by side: validation IoU against the step (real or
    /// synthetic set) as one chart, and a Markdown table of each run's best step.
    Curves(curves::Args),
    /// A bird's-eye PNG of a scan, voxel frame or prediction, in the class colours.
    Render(render::Args),
    /// The whole pipeline on built-in defaults: synthetic data, the shipped model, scores,
    /// pictures, a mesh and demo-out/report.md.
    Demo(demo::Args),
}

/// Where inference queries the MLP (`--full-grid`, `--band`), shared by `complete`, `eval`
/// and `demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct RegionArgs {
    /// Query the MLP at every lattice sample, as the reference does (same prediction as the
    /// default, several times slower; the default queries it only where a kept embedding is
    /// read and reuses the model's scene-independent background field elsewhere).
    #[arg(long, conflicts_with = "band")]
    full_grid: bool,
    /// Approximate and fastest: query only voxels within RADIUS voxels of those the last
    /// pruning kept and call everything else empty (differs from the reference protocol:
    /// see docs/RESULTS.md).
    #[arg(long, value_name = "RADIUS")]
    band: Option<usize>,
}

impl RegionArgs {
    /// The query region these flags select.
    pub fn region(&self) -> lode_nn::QueryRegion {
        match (self.full_grid, self.band) {
            (true, _) => lode_nn::QueryRegion::FullGrid,
            (false, Some(radius)) => lode_nn::QueryRegion::Band { radius },
            (false, None) => lode_nn::QueryRegion::Support,
        }
    }
}

/// Carving the space each scan saw empty out of a completion (`--carve`, `--no-carve`),
/// shared by `complete`, `eval` and `demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct CarveArgs {
    /// Remove from the completion every voxel that a ray of the scan crossed on its way to a
    /// surface (the scan saw it empty), each ray stopping max(MIN m, REL x its length) before
    /// the voxel it ends in. Not part of the paper's method. Default: the checkpoint's
    /// operating point (the shipped model: 1,0.1), else off.
    #[arg(long, value_name = "MIN,REL", num_args = 0..=1, default_missing_value = "1,0.1",
          conflicts_with = "no_carve")]
    carve: Option<lode_geom::Carving>,
    /// Do not carve, whatever the checkpoint's operating point says (the paper's protocol).
    #[arg(long)]
    no_carve: bool,
}

impl CarveArgs {
    /// The carving these flags select for `checkpoint` (its `carving` metadata by default).
    pub fn carving(
        &self,
        checkpoint: Option<&std::path::Path>,
    ) -> anyhow::Result<Option<lode_geom::Carving>> {
        if self.no_carve {
            return Ok(None);
        }
        if let Some(c) = self.carve {
            return Ok(Some(c));
        }
        match checkpoint {
            Some(ck) => Ok(lode_nn::Checkpoint::read(ck)?.operating_carving()?),
            None => Ok(None),
        }
    }
}

/// Extension B's label decision (`--no-label-bias`), shared by `complete` and `eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct LabelBiasArgs {
    /// Label with the reference's plain argmax at v_th, ignoring the per-class label biases
    /// and v_th scales the checkpoint records (`lode calibrate`).
    #[arg(long)]
    no_label_bias: bool,
}

impl LabelBiasArgs {
    /// Drops `model`'s label biases when the flag asks for the plain argmax; says on stderr
    /// when biases are applied (unless `quiet`).
    pub fn apply(&self, model: &mut lode_nn::Lode, quiet: bool) -> anyhow::Result<()> {
        if self.no_label_bias {
            model.set_label_bias(None)?;
            model.set_label_scale(None)?;
        } else if !quiet && (model.label_bias().is_some() || model.label_scale().is_some()) {
            eprintln!(
                "labels: the checkpoint's per-class label {} (lode calibrate; --no-label-bias for the reference's argmax at v_th)",
                match (model.label_bias().is_some(), model.label_scale().is_some()) {
                    (true, true) => "biases and v_th scales",
                    (true, false) => "biases",
                    _ => "v_th scales",
                }
            );
        }
        Ok(())
    }
}

/// Where the model runs.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum DeviceArg {
    /// The CPU (multithreaded).
    Cpu,
    /// The first CUDA GPU (needs a build with `--features cuda`).
    Cuda,
}

/// The candle device of a `--device` argument.
pub fn device(d: DeviceArg) -> anyhow::Result<candle_core::Device> {
    match d {
        DeviceArg::Cpu => Ok(candle_core::Device::Cpu),
        DeviceArg::Cuda if cfg!(feature = "cuda") => Ok(candle_core::Device::new_cuda(0)?),
        DeviceArg::Cuda => {
            anyhow::bail!("this `lode` was built without CUDA: rebuild with `--features cuda`")
        }
    }
}

/// glibc's malloc serves blocks above its mmap threshold (dynamic, at most 32 MiB) with fresh
/// mappings and trims the heap's free top back to the kernel, so the large buffers of every
/// step come back as new pages the kernel must fault in and zero, step after step. Serving
/// every block from the heap (no mmap) and keeping up to 2 GiB of freed heap: a SIREN fit
/// takes 3.2 M page faults instead of 11.7 M and 16.5 instead of 32-35 system CPU-seconds,
/// and extension A's dense decoder, whose buffers (160 MB for the logits of the grid) lie
/// above any threshold glibc allows, no longer spends a quarter of its step zeroing pages
/// (docs/RESULTS.md). The same output. Not glibc: nothing to do.
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; called before any other thread.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// Die quietly of SIGPIPE when the reader of stdout goes away (`lode score --json | head`), as
/// Unix tools do. Rust ignores SIGPIPE, so `println!` to a closed pipe panics instead: a
/// backtrace for a user who only wanted the first lines.
fn restore_sigpipe() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: resets one signal's disposition to the default; called before any other thread.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> ExitCode {
    // candle's CPU thread pool spins 25,000 times before parking an idle worker; next to
    // rayon's pool (the sparse kernels) on a 2-core machine the spinning steals the cores
    // doing the work. Parking at once measured 25-30 % faster training steps there
    // (docs/RESULTS.md). A value the user set wins.
    if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
        // SAFETY: first statement of main, before any thread exists.
        unsafe { std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", "0") };
    }
    tune_allocator();
    restore_sigpipe();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Inspect(a) => inspect::run(a),
        Command::Score(a) => score::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Voxelize(a) => voxelize::run(a),
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Fit(a) => fit::run(a),
        Command::Complete(a) => complete::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Curves(a) => curves::run(a),
        Command::Render(a) => render::run(a),
        Command::Demo(a) => demo::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Makes `model`'s background field at `resolution` ready (from the cache in
/// [`lode_nn::cache_dir`], else computed and cached), saying on stderr when it was computed.
fn prepare_background(
    model: &lode_nn::Lode,
    checkpoint: &std::path::Path,
    resolution: usize,
    region: lode_nn::QueryRegion,
) -> anyhow::Result<()> {
    let dir = lode_nn::cache_dir();
    let source = lode_nn::prepare_background(model, checkpoint, resolution, region, dir.as_deref())?;
    let line = source.to_string();
    if !line.is_empty() {
        eprintln!("{line}");
    }
    Ok(())
}

/// A dataset kind on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum KindArg {
    SemanticKitti,
    SemanticPoss,
}

impl From<KindArg> for lode_data::DatasetKind {
    fn from(k: KindArg) -> Self {
        match k {
            KindArg::SemanticKitti => Self::SemanticKitti,
            KindArg::SemanticPoss => Self::SemanticPoss,
        }
    }
}
