//! Tests of the generator: determinism, every written file read back, the ground truth is
//! what `lode voxelize` makes of the written sequence, and realism ranges that bracket the
//! real SemanticKITTI figures.

use std::path::{Path, PathBuf};

use super::*;
use crate::labelmap::DatasetKind;
use crate::voxelize::{VoxelizeConfig, voxelize_sequence};
use crate::{
    DatasetConfig, VoxelFrame, lidar_poses, read_calib, read_point_labels, read_poses, read_scan, read_times,
};

/// A small but complete configuration: full sensor, 5 following scans, two sequences of
/// 6 frames (11 scans).
fn small_config(seed: u64) -> SynthConfig {
    SynthConfig {
        seed,
        sequences: 2,
        frames: 6,
        truth: VoxelizeConfig {
            past_scans: 5,
            ..VoxelizeConfig::default()
        },
        ..SynthConfig::default()
    }
}

/// Simulates the scans of frame `t`'s window.
fn window_scans(sim: &SequenceSim, t: usize) -> SimScans {
    let mut scans = SimScans::new(sim.scans());
    let made: Vec<(usize, SimScan)> = sim
        .window(t)
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|f| (f, sim.scan(f)))
        .collect();
    for (f, scan) in made {
        scans.insert(f, scan);
    }
    scans
}

fn files_under(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_same_bytes_and_files_read_back() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let cfg = small_config(7);
    let mut calls = Vec::new();
    let summary = generate(&cfg, a.path(), &mut |p| calls.push((p.done, p.total))).unwrap();
    assert_eq!(calls, [(1, 4), (2, 4), (3, 4), (4, 4)]);
    // 6 frames and the 5 scans after them, per sequence.
    assert_eq!(summary.scans, 22);
    assert_eq!(summary.voxel_frames.len(), 4); // frames 0 and 5 of each sequence
    generate(&cfg, b.path(), &mut |_| {}).unwrap();
    let fa = files_under(a.path());
    assert_eq!(fa, files_under(b.path()));
    // 11 scans + 11 labels + 2 x 4 voxel files + poses, calib, times per sequence; split file.
    assert_eq!(fa.len(), 2 * (11 + 11 + 8 + 3) + 1);
    for f in &fa {
        let (x, y) = (
            std::fs::read(a.path().join(f)).unwrap(),
            std::fs::read(b.path().join(f)).unwrap(),
        );
        assert!(
            x == y,
            "{} differs between two runs with the same seed",
            f.display()
        );
    }
    // Another seed gives another dataset.
    let c = tempfile::tempdir().unwrap();
    let mut other = small_config(8);
    other.sequences = 1;
    other.frames = 1;
    generate(&other, c.path(), &mut |_| {}).unwrap();
    let scan = "sequences/00/velodyne/000000.bin";
    assert_ne!(
        std::fs::read(a.path().join(scan)).unwrap(),
        std::fs::read(c.path().join(scan)).unwrap()
    );

    // Everything reads back with our readers, and agrees with the simulation.
    let root = a.path();
    let split = DatasetConfig::for_root(root).unwrap();
    assert_eq!(split.splits.valid, vec!["01".to_string()]);
    assert_eq!(split.splits.train, vec!["00".to_string()]);
    let grid = VoxelGrid::SEMANTIC_KITTI;
    for seq in 0..2 {
        let dir = root.join("sequences").join(sequence_name(seq));
        let sim = SequenceSim::new(&cfg, seq);
        let calib = read_calib(dir.join("calib.txt")).unwrap();
        let tr = *calib.get("Tr").unwrap();
        let poses = lidar_poses(&read_poses(dir.join("poses.txt")).unwrap(), &tr);
        assert_eq!(poses.len(), 11);
        assert_eq!(read_times(dir.join("times.txt")).unwrap().len(), 11);
        // The recorded poses: the exact ones with centimetre registration errors.
        let first_inv = sim.recorded_pose(0).inverse();
        for (f, pose) in poses.iter().enumerate() {
            let want = first_inv * sim.recorded_pose(f);
            let off = (sim.recorded_pose(f).translation())
                .iter()
                .zip(sim.lidar_pose(f).translation())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(off > 0.0 && off < 0.2, "pose {f}: registration error {off} m");
            for r in 0..3 {
                for c in 0..4 {
                    assert!((pose.m[r][c] - want.m[r][c]).abs() < 1e-6, "pose {f} via Tr");
                }
            }
        }
        // The voxel files are what `lode voxelize` makes of the written sequence, frame for
        // frame and byte for byte (it also writes frame 10, whose window the sequence clips).
        let redo = tempfile::tempdir().unwrap();
        let v = voxelize_sequence(&dir, redo.path(), &cfg.truth, &|_, _| {}).unwrap();
        assert_eq!(v.frames.iter().map(|f| f.frame).collect::<Vec<_>>(), [0, 5, 10]);
        for f in [0u32, 5] {
            for ext in ["bin", "label", "invalid", "occluded"] {
                let ours = std::fs::read(crate::voxel_path(&dir, f, ext)).unwrap();
                let theirs = std::fs::read(redo.path().join(format!("voxels/{f:06}.{ext}"))).unwrap();
                assert!(
                    ours == theirs,
                    "sequence {seq} frame {f}: .{ext} differs from lode voxelize's"
                );
            }
        }
        assert!(
            !crate::voxel_path(&dir, 10, "bin").exists(),
            "frame 10 is past `frames`"
        );
        for f in 0..11 {
            let scan = read_scan(dir.join("velodyne").join(format!("{f:06}.bin"))).unwrap();
            let labels = read_point_labels(dir.join("labels").join(format!("{f:06}.label"))).unwrap();
            assert_eq!(scan.len(), labels.len());
            assert!(scan.dropped_non_finite.is_empty());
            assert!(scan.remission.iter().all(|r| (0.0..=1.0).contains(r)));
            // Every point carries a class.
            assert!(
                labels.semantic.iter().all(|&l| l != 0),
                "scan {f}: unlabelled points"
            );
            if f % 5 != 0 || f >= 6 {
                continue;
            }
            let frame = VoxelFrame::read(&dir, f as u32).unwrap();
            let gt = frame.labels.clone().unwrap();
            let occluded = crate::read_voxel_bits(crate::voxel_path(&dir, f as u32, "occluded")).unwrap();
            // The input is the frame's own scan voxelised, within the voxelizer's 2.5-70 m
            // and outside its box around the car.
            let mut input = vec![false; grid.len()];
            for p in &scan.points {
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                let car = p[0] < 3.0 && p[0] > -2.0 && p[1].abs() < 2.0;
                // Points within a millimetre of a range limit may round either way.
                if (r - 2.5).abs() < 1e-3 || (r - 70.0).abs() < 1e-3 || !(2.5..=70.0).contains(&r) || car {
                    continue;
                }
                if let Some(v) = grid.voxel_of(*p) {
                    input[grid.linear(v)] = true;
                }
            }
            // The voxelizer moves the points by its float32 `inv(P_t) * P_t`, so a point on a
            // voxel boundary may land in the neighbour.
            let missed = (0..grid.len()).filter(|&k| input[k] && !frame.input[k]).count();
            let extra = (0..grid.len()).filter(|&k| frame.input[k] && !input[k]).count();
            let n = input.iter().filter(|&&b| b).count();
            assert!(n > 1000, "frame {f}: {n} input voxels");
            assert!(
                missed + extra < n / 100,
                "frame {f}: .bin is not the voxelised scan ({missed} missing, {extra} extra of {n})"
            );
            for k in 0..grid.len() {
                // The ground truth holds every input voxel.
                assert!(
                    !frame.input[k] || gt[k] != 0,
                    "input voxel {k} empty in the ground truth"
                );
                assert!(
                    !(frame.invalid[k] && gt[k] != 0),
                    "voxel {k} both invalid and occupied"
                );
                // As in SemanticKITTI's files, an occupied voxel occludes itself.
                assert!(
                    gt[k] == 0 || occluded[k],
                    "occupied voxel {k} not marked occluded"
                );
            }
        }
    }
}

/// The realism ranges: each contains the real SemanticKITTI figures of sequence 00
/// (points per scan 121k-125k, occupied input voxels 9.5k-12.8k, invalid fraction 25-40%,
/// occluded fraction 64-72%)
/// and the synthetic frames must fall in it too. Default configuration, full window.
#[test]
fn statistics_bracket_real_semantickitti() {
    let cfg = SynthConfig {
        frames: 1,
        ..SynthConfig::default()
    };
    let mut stats = Vec::new();
    for seq in 0..2 {
        let sim = SequenceSim::new(&cfg, seq);
        let scans = window_scans(&sim, 0);
        let truth = sim
            .truth(&sim.voxelizer_poses().unwrap(), &scans, 0)
            .unwrap()
            .unwrap();
        let own = scans.scan(0).unwrap();
        stats.push(FrameStats::of(seq, 0, &own.points, &truth));
    }
    for s in &stats {
        assert!((105_000..=145_000).contains(&s.points), "points per scan {s:?}");
        assert!(
            (45_000..=80_000).contains(&s.points_in_grid),
            "points in grid {s:?}"
        );
        assert!(
            (7_000..=17_000).contains(&s.input_voxels),
            "occupied input voxels {s:?}"
        );
        assert!(
            (0.12..=0.45).contains(&s.invalid_fraction),
            "invalid fraction {s:?}"
        );
        assert!(
            (0.15..=0.80).contains(&s.occluded_fraction),
            "occluded fraction {s:?}"
        );
        assert!(
            s.label_voxels > 3 * s.input_voxels,
            "accumulation should densify {s:?}"
        );
    }
}

#[test]
fn config_round_trips_through_toml() {
    let cfg = SynthConfig::default();
    assert_eq!(SynthConfig::from_toml(&cfg.to_toml()).unwrap(), cfg);
    let partial = SynthConfig::from_toml("frames = 7\n[sensor]\nazimuth_steps = 100\n").unwrap();
    assert_eq!(partial.frames, 7);
    assert_eq!(partial.sensor.azimuth_steps, 100);
    assert_eq!(partial.sensor.elevations_deg.len(), 64);
    assert!(SynthConfig::from_toml("no_such_key = 1\n").is_err());
    let el = hdl64e_elevations();
    assert!((el[0] - 2.0).abs() < 1e-6 && (el[63] + 24.9).abs() < 1e-4);
}

#[test]
#[ignore = "probe: prints figures"]
fn probe() {
    let cfg = SynthConfig {
        frames: 1,
        ..SynthConfig::default()
    };
    for seq in 0..4 {
        let t0 = std::time::Instant::now();
        let sim = SequenceSim::new(&cfg, seq);
        eprintln!(
            "world: {} prims, {} movers, {:?}",
            sim.world().bvh.len(),
            sim.world().movers.len(),
            t0.elapsed()
        );
        let t0 = std::time::Instant::now();
        let scans = window_scans(&sim, 0);
        eprintln!("{} scans {:?}", sim.window(0).count(), t0.elapsed());
        let t0 = std::time::Instant::now();
        let truth = sim
            .truth(&sim.voxelizer_poses().unwrap(), &scans, 0)
            .unwrap()
            .unwrap();
        let st = FrameStats::of(seq, 0, &scans.scan(0).unwrap().points, &truth);
        eprintln!("truth {:?}: {st:?}", t0.elapsed());
    }
}

#[test]
fn birds_eye_picture_shows_the_top_voxel() {
    let g = VoxelGrid::SEMANTIC_KITTI;
    let mut labels = vec![0u16; g.len()];
    labels[g.linear([0, 255, 3])] = 40; // nearest, leftmost column: bottom-left pixel
    labels[g.linear([0, 255, 31])] = 50; // above it: the picture shows this one
    let pic = birds_eye(&[(&labels, None)], 1);
    assert_eq!(pic.width, 256);
    assert_eq!(pic.rgb.len(), pic.width * pic.height * 3);
    let px = |x: usize, y: usize| &pic.rgb[(y * pic.width + x) * 3..(y * pic.width + x) * 3 + 3];
    assert_eq!(px(0, 255), class_colour(50));
    assert_eq!(px(1, 255), [20, 20, 20]);
}

/// `configs/synth.toml` documents the defaults: it must parse to exactly them.
#[test]
fn configs_synth_toml_is_the_default() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/synth.toml");
    let cfg = SynthConfig::load(&path).unwrap();
    assert_eq!(
        cfg,
        SynthConfig::default(),
        "update configs/synth.toml with the defaults"
    );
}

#[test]
#[ignore = "prints the default configuration as TOML"]
fn print_default_config() {
    println!("{}", SynthConfig::default().to_toml());
}

/// Nothing written depends on the number of threads: one thread and the default pool give
/// the same scans and the same ground truth.
#[test]
fn results_do_not_depend_on_thread_count() {
    let cfg = small_config(3);
    let sim = SequenceSim::new(&cfg, 1);
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let scans = window_scans(&sim, 0);
    let single = one.install(|| window_scans(&sim, 0));
    for f in sim.window(0) {
        assert!(
            scans.scan(f) == single.scan(f),
            "scan {f} differs between thread counts"
        );
    }
    let poses = sim.voxelizer_poses().unwrap();
    let t = sim.truth(&poses, &scans, 0).unwrap();
    let t1 = one.install(|| sim.truth(&poses, &single, 0)).unwrap();
    assert!(
        t.is_some() && t == t1,
        "ground truth differs between thread counts"
    );
    // A window scan missing from memory is an error, not a panic.
    let mut partial = scans.clone();
    partial.drop_before(3);
    let e = sim.truth(&poses, &partial, 0).unwrap_err().to_string();
    assert!(e.contains("scan 1 in memory") && e.contains("not held"), "{e}");
}

/// Styles: a sequence takes its style's overrides and keeps every other key; the draw is
/// seeded and follows the weights; a style naming an unknown or mistyped key is refused at
/// load time; a dataset written without scans has voxels but no velodyne/.
#[test]
fn styles_override_keys_and_are_checked() {
    let text = r#"
        seed = 3
        [[styles]]
        name = "open"
        world = { building_probability = 0.1, lanes_per_direction = [2, 3] }
        sensor = { mount_height = 1.6 }
        [[styles]]
        name = "never"
        weight = 0.0
    "#;
    let cfg = SynthConfig::from_toml(text).unwrap();
    let (open, name) = cfg.for_sequence(0);
    assert_eq!(name.as_deref(), Some("open"));
    assert_eq!(open.world.building_probability, 0.1);
    assert_eq!(open.world.lanes_per_direction, [2, 3]);
    assert_eq!(open.sensor.mount_height, 1.6);
    assert!(open.styles.is_empty());
    // Everything else is the base configuration.
    let mut back = open.clone();
    back.world.building_probability = cfg.world.building_probability;
    back.world.lanes_per_direction = cfg.world.lanes_per_direction;
    back.sensor.mount_height = cfg.sensor.mount_height;
    assert_eq!(
        back,
        SynthConfig {
            styles: Vec::new(),
            ..cfg.clone()
        }
    );
    // Weight 0 is never drawn; the draw is the same every time.
    assert!((0..200).all(|i| cfg.style_of(i) == Some(0)));
    let two =
        SynthConfig::from_toml("[[styles]]\nname = \"a\"\n[[styles]]\nname = \"b\"\nweight = 3.0\n").unwrap();
    let b = (0..1000).filter(|&i| two.style_of(i) == Some(1)).count();
    assert!((650..850).contains(&b), "{b} of 1000 draws of weight 3 against 1");
    assert_eq!(
        (0..50).map(|i| two.style_of(i)).collect::<Vec<_>>(),
        (0..50).map(|i| two.style_of(i)).collect::<Vec<_>>()
    );
    // Bad styles are errors that name the style and the key.
    let e = SynthConfig::from_toml("[[styles]]\nname = \"x\"\nworld = { buildng_probability = 0.1 }\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("\"x\"") && e.contains("buildng_probability"), "{e}");
    let e = SynthConfig::from_toml("[[styles]]\nname = \"y\"\nsensor = { mount_height = \"high\" }\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("\"y\"") && e.contains("sensor"), "{e}");
    assert!(SynthConfig::from_toml("[[styles]]\nname = \"z\"\nweight = 0.0\n").is_err());
    // The shipped variety configuration loads.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/synth-variety.toml");
    let v = SynthConfig::load(&path).unwrap();
    assert!(v.styles.len() >= 3 && !v.write_scans);
    let level = SynthConfig::load(path.with_file_name("synth-variety-level.toml")).unwrap();
    assert_eq!(level.styles.len(), v.styles.len());
    assert!((0..level.styles.len()).all(|i| level.with_style(i).unwrap().sensor.mount_tilt_deg == 0.0));
    let kitti = SynthConfig::load(path.with_file_name("synth-kitti-400.toml")).unwrap();
    assert!(kitti.styles.is_empty() && kitti.sequences == 20 && !kitti.write_scans);
    // The shipped model's training data: SemanticKITTI's sensor, labels and ground truth in
    // the simulated SemanticPOSS's campus world, nothing else changed.
    let campus = SynthConfig::load(path.with_file_name("synth-kitti-campus.toml")).unwrap();
    let (default, poss) = (SynthConfig::default(), SynthConfig::semantic_poss());
    assert_eq!(campus.dataset, default.dataset);
    assert_eq!((&campus.sensor, &campus.truth), (&default.sensor, &default.truth));
    assert_eq!((&campus.world, &campus.ego), (&poss.world, &poss.ego));
    assert_eq!(
        (campus.seed, campus.sequences, campus.frames),
        (default.seed, default.sequences, default.frames)
    );
    assert!(campus.styles.is_empty());

    // Without scans: voxels/ and poses, no velodyne/ or labels/; the same voxel files as
    // with them (the scans are simulated for the voxelizer all the same).
    let d = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        write_scans: false,
        sequences: 1,
        ..small_config(4)
    };
    let summary = generate(&cfg, d.path(), &mut |_| {}).unwrap();
    let seq = d.path().join("sequences/00");
    assert!(!seq.join("velodyne").exists() && !seq.join("labels").exists());
    assert!(seq.join("poses.txt").exists());
    assert_eq!(summary.voxel_frames.len(), 2);
    assert_eq!(summary.scans, 11);
    assert!(VoxelFrame::read(&seq, 5).unwrap().labels.is_some());
    let w = tempfile::tempdir().unwrap();
    generate(
        &SynthConfig {
            write_scans: true,
            ..cfg.clone()
        },
        w.path(),
        &mut |_| {},
    )
    .unwrap();
    for f in [0u32, 5] {
        for ext in ["bin", "label", "invalid", "occluded"] {
            let a = std::fs::read(crate::voxel_path(&seq, f, ext)).unwrap();
            let b = std::fs::read(crate::voxel_path(w.path().join("sequences/00"), f, ext)).unwrap();
            assert!(a == b, "frame {f} .{ext} depends on write_scans");
        }
    }
    // A ground-truth grid other than SemanticKITTI's is refused, naming the keys.
    let e = SynthConfig::from_toml("[truth]\nvoxel_size = 0.4\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("256 x 256 x 32") && e.contains("voxel_size"), "{e}");
    let e = SynthConfig::from_toml("[truth]\nwindow_past = 45\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("window_past"), "{e}");
    let none = SynthConfig {
        frames: 0,
        ..small_config(1)
    };
    let e = generate(&none, d.path().join("none"), &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("frames must be at least 1"), "{e}");
}

#[test]
#[ignore = "prints the SemanticPOSS preset as TOML"]
fn print_poss_config() {
    println!("{}", SynthConfig::semantic_poss().to_toml());
}

/// `configs/synth-semanticposs.toml` is the SemanticPOSS preset, and a file that only says
/// `dataset = "semantic-poss"` gets it too.
#[test]
fn configs_synth_semanticposs_toml_is_the_preset() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/synth-semanticposs.toml");
    assert_eq!(SynthConfig::load(&path).unwrap(), SynthConfig::semantic_poss());
    let short =
        SynthConfig::from_toml("dataset = \"semantic-poss\"\nframes = 7\n[sensor]\nmount_height = 1.9\n")
            .unwrap();
    let mut want = SynthConfig::semantic_poss();
    want.frames = 7;
    want.sensor.mount_height = 1.9;
    assert_eq!(short, want);
    assert_eq!(
        SynthConfig::from_toml_for("frames = 7", Some(DatasetKind::SemanticPoss))
            .unwrap()
            .sensor,
        SynthConfig::semantic_poss().sensor
    );
    // A file for one dataset asked for as the other, and a POSS sensor that is not 40 x 1800.
    assert!(
        SynthConfig::from_toml_for("dataset = \"semantic-kitti\"", Some(DatasetKind::SemanticPoss)).is_err()
    );
    let e =
        SynthConfig::from_toml("dataset = \"semantic-poss\"\n[sensor]\nazimuth_steps = 2000\n").unwrap_err();
    assert!(e.to_string().contains("40 x 1800"), "{e}");
    let e = SynthConfig::from_toml("[sensor]\nazimuth_offsets_deg = [0.5]\n").unwrap_err();
    assert!(e.to_string().contains("1 azimuth offsets for 64 lines"), "{e}");
}

/// A small SemanticPOSS configuration: the preset with 5 following scans.
fn small_poss_config(seed: u64) -> SynthConfig {
    let mut cfg = SynthConfig::semantic_poss();
    cfg.seed = seed;
    cfg.sequences = 1;
    cfg.frames = 6;
    cfg.truth.past_scans = 5;
    cfg
}

/// Wraps an angle difference in degrees to [-180, 180).
fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

/// The simulated Pandar40, measured from its points alone (directions in the sensor frame)
/// and the tag's pixels: each row's elevation is one of the 40 calibrated lines, each row's
/// azimuths sit at the line's offset from its firing's nominal azimuth, at most 72,000
/// points in row-major pixel order; every label is a SemanticPOSS id.
#[test]
fn poss_scan_recovers_the_pandar40() {
    let cfg = small_poss_config(11);
    let sim = SequenceSim::new(&cfg, 0);
    let scan = sim.scan(0);
    let n = scan.points.len();
    assert!(n > 30_000 && n <= 72_000, "{n} points");
    assert_eq!(scan.pixels.len(), n);
    assert!(
        scan.pixels.windows(2).all(|w| w[0] < w[1]),
        "pixels not in row-major order"
    );
    let elevations = pandar40_elevations();
    let offsets = pandar40_azimuth_offsets();
    for (row, (&el, &off)) in elevations.iter().zip(&offsets).enumerate() {
        let pts: Vec<(usize, [f32; 3])> = scan
            .pixels
            .iter()
            .zip(&scan.points)
            .filter(|(px, _)| px[0] as usize == row)
            .map(|(px, p)| (px[1] as usize, *p))
            .collect();
        assert!(pts.len() > 200, "line {row}: {} points", pts.len());
        for &(col, [x, y, z]) in &pts {
            let (x, y, z) = (x as f64, y as f64, z as f64);
            let e = z.atan2(x.hypot(y)).to_degrees();
            assert!((e - el as f64).abs() < 2e-3, "line {row}: elevation {e} vs {el}");
            // Nominal azimuth of firing `col`, counter-clockwise from x: 180 - 360 (j + 0.5) / 1800.
            let nominal = 180.0 - 360.0 * (col as f64 + 0.5) / 1800.0;
            let measured = wrap_deg(nominal - y.atan2(x).to_degrees());
            assert!(
                (measured - off as f64).abs() < 2e-3,
                "line {row}: offset {measured} vs {off}"
            );
        }
    }
    // The first ground ring ahead: the lowest line (-15.444 degrees) from 1.73 m meets flat
    // ground at 1.73 / tan(15.444 degrees) = 6.26 m (the mount's tilt and the road's grade
    // move it by a few decimetres).
    let first = scan
        .points
        .iter()
        .zip(&scan.semantic)
        .filter(|(p, l)| **l == poss::GROUND && p[0] > 0.0 && p[1].abs() < 0.5)
        .map(|(p, _)| p[0])
        .fold(f32::INFINITY, f32::min);
    assert!(
        (5.8..6.8).contains(&first),
        "first ground ring ahead at {first} m"
    );
    // Consecutive lines 0.33-1 degree apart, as the calibration says.
    let gaps: Vec<f32> = elevations.windows(2).map(|w| w[0] - w[1]).collect();
    assert!(gaps.iter().all(|&g| (0.32..1.0).contains(&g)), "{gaps:?}");
    let map = crate::LabelMap::semantic_poss();
    assert!(
        scan.semantic.iter().all(|&l| map.raw_name(l).is_some()),
        "a non-POSS label"
    );
    for id in [poss::PERSON, poss::GROUND, poss::PLANTS, poss::BUILDING] {
        assert!(scan.semantic.contains(&id), "no point of class {id}");
    }
}

/// POSS labels through the learning map, checked against the map file itself: trash can
/// and cone/stone become ignored (255), the generator's other classes land on the 11 named
/// completion classes, and SemanticKITTI's labelling of the same world is unchanged by the
/// generator-only ids.
#[test]
fn poss_labels_through_the_learning_map() {
    let file: toml::Table = toml::from_str(include_str!("../../data/semantic-poss.toml")).unwrap();
    let lm = file["learning_map"].as_table().unwrap();
    assert_eq!(lm["14"].as_integer(), Some(0));
    assert_eq!(lm["16"].as_integer(), Some(0));
    let lut = crate::LabelMap::semantic_poss().completion_lut();
    let poss_of = |c: u16| dataset_label(DatasetKind::SemanticPoss, c);
    assert_eq!(lut.map(poss_of(class::TRASH_CAN)), crate::IGNORED);
    assert_eq!(lut.map(poss_of(class::CONE)), crate::IGNORED);
    assert_eq!(
        lut.map(poss_of(class::OTHER_OBJECT)),
        0,
        "other-object is unlabeled in POSS"
    );
    let expect = [
        (class::MOVING_PERSON, 1),
        (class::PERSON_GROUP, 1),
        (class::MOVING_BICYCLIST, 2),
        (class::MOVING_CAR, 3),
        (class::TRUCK, 3),
        (class::TRUNK, 4),
        (class::VEGETATION, 5),
        (class::TRAFFIC_SIGN, 6),
        (class::POLE, 7),
        (class::BUILDING, 8),
        (class::FENCE, 9),
        (class::RIDDEN_BICYCLE, 10),
        (class::MOTORCYCLE, 10),
        (class::SIDEWALK, 11),
        (class::LANE_MARKING, 11),
    ];
    for (c, want) in expect {
        let raw = poss_of(c);
        assert_eq!(
            lm[&raw.to_string()].as_integer(),
            Some(want),
            "class {c} -> raw {raw}"
        );
        assert_eq!(lut.map(raw), want as u8);
    }
    let kitti = |c: u16| dataset_label(DatasetKind::SemanticKitti, c);
    assert_eq!(
        [
            kitti(class::TRASH_CAN),
            kitti(class::CONE),
            kitti(class::PERSON_GROUP),
            kitti(class::RIDDEN_BICYCLE),
            kitti(class::CAR)
        ],
        [
            class::OTHER_OBJECT,
            class::OTHER_OBJECT,
            class::PERSON,
            class::MOVING_BICYCLIST,
            class::CAR
        ]
    );
}

/// A simulated SemanticPOSS dataset: tags that the reader accepts and that rebuild each
/// scan's range image, `kind = "semantic-poss"`, and ground truth equal to what the
/// voxelizer makes of the written files with the same configuration; with trash cans and
/// cones ignored instead, the files and the in-memory path still agree, and no voxel keeps
/// those ids.
#[test]
fn poss_dataset_reads_back_and_its_truth_is_the_voxelizers() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small_poss_config(4);
    let summary = generate(&cfg, dir.path(), &mut |_| {}).unwrap();
    assert_eq!(summary.voxel_frames.len(), 2);
    let seq_dir = dir.path().join("sequences/00");
    let seq = crate::PossSequence::open(&seq_dir).unwrap();
    assert_eq!(seq.len(), 11);
    seq.check().unwrap();
    seq.require_poses().unwrap();
    let sim = SequenceSim::new(&cfg, 0);
    let poses = seq.lidar_poses().unwrap();
    assert_eq!(poses.len(), 11);
    // Relative to the first scan, as the recorded poses (within the text's rounding).
    let want = sim.recorded_pose(0).inverse() * sim.recorded_pose(7);
    for (r, row) in poses[7].m.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            assert!(
                (v - want.m[r][c]).abs() < 1e-9,
                "pose 7 [{r}][{c}]: {v} vs {}",
                want.m[r][c]
            );
        }
    }
    let f = seq.read_frame(3).unwrap();
    assert_eq!(
        f.pixels,
        sim.scan(3).pixels,
        "the tag rebuilds the simulated pixels"
    );
    let index = crate::DatasetIndex::open(dir.path()).unwrap();
    assert_eq!(index.config.kind, DatasetKind::SemanticPoss);
    assert_eq!(index.config.kind.label_map().num_classes(), 12);

    let out = tempfile::tempdir().unwrap();
    voxelize_sequence(&seq_dir, out.path(), &cfg.truth, &|_, _| {}).unwrap();
    for t in [0u32, 5] {
        for ext in ["bin", "label", "invalid", "occluded"] {
            let a = std::fs::read(voxel_path(&seq_dir, t, ext)).unwrap();
            let b = std::fs::read(voxel_path(out.path(), t, ext)).unwrap();
            assert!(a == b, "frame {t} .{ext} differs between memory and files");
        }
    }
    // The ignore list is what is applied: with 14 and 16 ignored, files and memory agree,
    // and those ids vanish from the labels where the preset kept them.
    let ignoring = VoxelizeConfig {
        ignore: vec![poss::TRASHCAN as u32, poss::CONE_STONE as u32],
        ..cfg.truth.clone()
    };
    let poses = sim.voxelizer_poses().unwrap();
    let mut kept = 0;
    for t in [0usize, 5] {
        let scans = window_scans(&sim, t);
        let mem = voxelize_frame_in_memory(&poses, &scans, &ignoring, t)
            .unwrap()
            .unwrap();
        let input = crate::voxelize::VoxelizerInput::open(&seq_dir).unwrap();
        let files = crate::voxelize::voxelize_frame(&input, &ignoring, t)
            .unwrap()
            .unwrap();
        assert!(
            mem == files,
            "frame {t}: memory and files differ with the ignore list"
        );
        assert!(
            !mem.labels
                .iter()
                .any(|&l| l == poss::TRASHCAN || l == poss::CONE_STONE)
        );
        let preset = crate::VoxelFrame::read(&seq_dir, t as u32)
            .unwrap()
            .labels
            .unwrap();
        kept += preset
            .iter()
            .filter(|&&l| l == poss::TRASHCAN || l == poss::CONE_STONE)
            .count();
    }
    assert!(
        kept > 0,
        "the preset should keep trash-can or cone voxels in these frames"
    );
}
