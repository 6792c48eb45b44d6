//! Every malformed input gives a typed error that names the file and what was wrong; the
//! property tests at the end feed every reader random, truncated and oversized files.

use std::path::Path;

use lode_data::{
    DataError, read_calib, read_labelled_scan, read_point_labels, read_poses, read_scan, read_times,
    read_voxel_bits, read_voxel_labels, write_scan,
};

fn write(path: &Path, bytes: &[u8]) {
    std::fs::write(path, bytes).unwrap();
}

fn msg(e: &DataError) -> String {
    e.to_string()
}

#[test]
fn truncated_scan() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000000.bin");
    write(&p, &[0u8; 16 * 3 + 5]);
    let e = read_scan(&p).unwrap_err();
    assert!(matches!(e, DataError::WrongSize { found: 53, .. }), "{e:?}");
    assert!(
        msg(&e).contains("000000.bin") && msg(&e).contains("multiple of 16"),
        "{e}"
    );
}

#[test]
fn empty_scan() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000001.bin");
    write(&p, &[]);
    let e = read_scan(&p).unwrap_err();
    assert!(
        msg(&e).contains("000001.bin") && msg(&e).contains("empty scan"),
        "{e}"
    );
}

#[test]
fn all_nan_scan_is_empty() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000002.bin");
    let mut b = Vec::new();
    for v in [f32::NAN, 1.0, 2.0, 0.5, 1.0, f32::INFINITY, 2.0, 0.5] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    write(&p, &b);
    let e = read_scan(&p).unwrap_err();
    assert!(msg(&e).contains("all 2 points have NaN or infinite"), "{e}");
}

#[test]
fn nan_points_dropped_with_labels_aligned() {
    let d = tempfile::tempdir().unwrap();
    let s = d.path().join("000003.bin");
    let l = d.path().join("000003.label");
    let mut b = Vec::new();
    for v in [1.0f32, 0.0, 0.0, 0.1, f32::NAN, 0.0, 0.0, 0.1, 3.0, 0.0, 0.0, 0.1] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    write(&s, &b);
    let mut lb = Vec::new();
    for v in [40u32, 10, 50] {
        lb.extend_from_slice(&v.to_le_bytes());
    }
    write(&l, &lb);
    let (scan, labels) = read_labelled_scan(&s, &l).unwrap();
    assert_eq!(scan.dropped_non_finite, vec![1]);
    assert_eq!(labels.semantic, vec![40, 50]);
    // Labels for a different number of points.
    write(&l, &lb[..8]);
    let e = read_labelled_scan(&s, &l).unwrap_err();
    assert!(
        msg(&e).contains("000003.label") && msg(&e).contains("2 labels for a scan of 3 points"),
        "{e}"
    );
}

#[test]
fn writer_refuses_non_finite_points() {
    let d = tempfile::tempdir().unwrap();
    let e = write_scan(d.path().join("x.bin"), &[[0.0, f32::NAN, 0.0]], &[0.0]).unwrap_err();
    assert!(msg(&e).contains("not finite"), "{e}");
}

#[test]
fn truncated_point_labels() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000000.label");
    write(&p, &[0u8; 7]);
    let e = read_point_labels(&p).unwrap_err();
    assert!(
        msg(&e).contains("000000.label") && msg(&e).contains("found 7 bytes"),
        "{e}"
    );
}

#[test]
fn voxel_files_of_wrong_size() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000000.invalid");
    write(&p, &[0u8; 1000]);
    let e = read_voxel_bits(&p).unwrap_err();
    assert!(
        matches!(&e, DataError::WrongSize { expected, found: 1000, .. } if expected == "262144 bytes"),
        "{e:?}"
    );
    let p = d.path().join("000000.label");
    write(&p, &[0u8; 262_144]);
    let e = read_voxel_labels(&p).unwrap_err();
    assert!(
        msg(&e).contains("expected 4194304 bytes, found 262144 bytes"),
        "{e}"
    );
}

#[test]
fn missing_file_is_named() {
    let e = read_voxel_bits("/nonexistent/voxels/000000.bin").unwrap_err();
    assert!(matches!(e, DataError::Missing { .. }), "{e:?}");
    assert!(msg(&e).contains("/nonexistent/voxels/000000.bin"), "{e}");
}

#[test]
fn malformed_poses() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("poses.txt");
    let good = "1 0 0 0 0 1 0 0 0 0 1 0\n";
    write(&p, format!("{good}1 0 0 0 0 1 0 0 0 0 1\n").as_bytes());
    let e = read_poses(&p).unwrap_err();
    assert!(matches!(e, DataError::Parse { line: 2, .. }), "{e:?}");
    assert!(
        msg(&e).contains("poses.txt:2") && msg(&e).contains("found 11"),
        "{e}"
    );
    write(&p, format!("{good}1 0 0 0 0 1 0 x 0 0 1 0\n").as_bytes());
    assert!(msg(&read_poses(&p).unwrap_err()).contains("found \"x\""));
    write(&p, format!("{good}1 0 0 nan 0 1 0 0 0 0 1 0\n").as_bytes());
    assert!(msg(&read_poses(&p).unwrap_err()).contains("not finite"));
    write(&p, format!("{good}1 0 0 0 0 1 0 0 0 0 1 0 5\n").as_bytes());
    assert!(msg(&read_poses(&p).unwrap_err()).contains("found more"));
    write(&p, format!("{good}\n{good}").as_bytes());
    assert!(
        matches!(read_poses(&p).unwrap_err(), DataError::Parse { line: 2, .. }),
        "a blank line inside"
    );
}

#[test]
fn malformed_calib() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("calib.txt");
    write(&p, b"P0: 1 0 0 0 0 1 0 0 0 0 1 0\n");
    let e = read_calib(&p).unwrap_err();
    assert!(msg(&e).contains("calib.txt") && msg(&e).contains("Tr"), "{e}");
    write(&p, b"P0 1 0 0 0 0 1 0 0 0 0 1 0\n");
    let e = read_calib(&p).unwrap_err();
    assert!(matches!(e, DataError::Parse { line: 1, .. }), "{e:?}");
    write(&p, b"Tr: 1 0 0 0 0 1 0 0 0 0 1\n");
    assert!(msg(&read_calib(&p).unwrap_err()).contains("calib.txt:1"));
    write(&p, b"Tr: 0 0 0 0 0 0 0 0 0 0 0 0\n");
    assert!(msg(&read_calib(&p).unwrap_err()).contains("singular"));
}

#[test]
fn malformed_times() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("times.txt");
    write(&p, b"0.0\n0.1\nabc\n");
    assert!(matches!(
        read_times(&p).unwrap_err(),
        DataError::Parse { line: 3, .. }
    ));
    write(&p, b"0.0\n0.2\n0.1\n");
    assert!(msg(&read_times(&p).unwrap_err()).contains("backwards"));
}

// ---------------------------------------------------------------------------------------------
// Every reader against random bytes, truncations of a valid file and a valid file with bytes
// appended: it returns (no panic), an error names the file, a fixed-size or record format
// accepts only the sizes it can hold, and nothing is written next to the file.
// ---------------------------------------------------------------------------------------------

mod random_inputs {
    use std::collections::BTreeMap;
    use std::panic::{AssertUnwindSafe, catch_unwind};
    use std::path::{Path, PathBuf};
    use std::sync::LazyLock;

    use lode_data::poss::{TAG_BYTES, read_tag};
    use lode_data::voxelize::{SequencePoses, VoxelizeConfig};
    use lode_data::{
        BITS_BYTES, Calib, DatasetConfig, DatasetIndex, DatasetKind, FrameInput, LABEL_BYTES, LabelMap,
        SynthConfig, VoxelFrame, calib_text, read_calib, read_labelled_scan, read_point_labels, read_poses,
        read_scan, read_scan_xyz, read_times, read_voxel_bits, read_voxel_labels,
    };
    use proptest::prelude::*;
    use proptest::test_runner::TestCaseError;
    use rand::{RngCore, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Cases per reader: enough to hit each kind of input many times, few enough that the
    /// whole file runs in seconds (the 4 MiB label volumes dominate).
    const CASES: u32 = 64;

    /// Whether a reader must accept a file of `len` bytes: `Some(true)` yes, `Some(false)` no,
    /// `None` when the size alone does not decide (text, where a cut at a line end is a valid
    /// shorter file, and fixed-size files whose content is checked too).
    type SizeRule = fn(usize) -> Option<bool>;

    /// Every file under `dir` with its bytes.
    fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
        let mut out = BTreeMap::new();
        let mut stack = vec![dir.to_path_buf()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    out.insert(p.clone(), Vec::new());
                    stack.push(p);
                } else {
                    out.insert(p.clone(), std::fs::read(&p).unwrap());
                }
            }
        }
        out
    }

    /// `bytes` as the file `name` in a fresh directory, beside the valid files `beside`, then
    /// `read` on `target` (the file itself unless the reader takes a directory), with the
    /// checks above; an error must name the file `name`.
    fn check<T, E: std::fmt::Display>(
        reader: &str,
        (name, bytes): (&str, &[u8]),
        beside: &[(&str, &[u8])],
        rule: SizeRule,
        target: impl Fn(&Path) -> PathBuf,
        read: impl Fn(&Path) -> Result<T, E>,
    ) -> Result<(), TestCaseError> {
        let dir = tempfile::tempdir().unwrap();
        for (n, b) in beside.iter().chain([&(name, bytes)]) {
            let p = dir.path().join(n);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(&p, b).unwrap();
        }
        let file = dir.path().join(name);
        let before = snapshot(dir.path());
        let got = catch_unwind(AssertUnwindSafe(|| read(&target(dir.path()))));
        let Ok(got) = got else {
            return Err(TestCaseError::fail(format!(
                "{reader} panicked on a {}-byte {name}",
                bytes.len()
            )));
        };
        prop_assert_eq!(
            &snapshot(dir.path()),
            &before,
            "{} changed the directory of {}",
            reader,
            name
        );
        match (got, rule(bytes.len())) {
            (Ok(_), Some(false)) => {
                return Err(TestCaseError::fail(format!(
                    "{reader} accepted a {}-byte {name}",
                    bytes.len()
                )));
            }
            (Err(e), Some(true)) if is_size_error(&e.to_string()) => {
                return Err(TestCaseError::fail(format!(
                    "{reader} refused the size of a {}-byte {name}: {e}",
                    bytes.len()
                )));
            }
            (Err(e), _) => {
                let shown = file.display().to_string();
                prop_assert!(
                    e.to_string().contains(&shown),
                    "{reader}: {e} does not name {shown}"
                );
            }
            (Ok(_), _) => {}
        }
        Ok(())
    }

    fn is_size_error(message: &str) -> bool {
        message.contains("wrong size")
    }

    /// `len` bytes from `seed`.
    fn noise(seed: u64, len: usize) -> Vec<u8> {
        let mut v = vec![0u8; len];
        ChaCha8Rng::seed_from_u64(seed).fill_bytes(&mut v);
        v
    }

    /// Random bytes (of a length up to `max_random`, or exactly `exact` when given), a valid
    /// file cut anywhere short of its end, or a valid file with 1-64 random bytes appended.
    fn inputs(valid: &'static [u8], max_random: usize, exact: Option<usize>) -> BoxedStrategy<Vec<u8>> {
        let random = (any::<u64>(), 0..=max_random).prop_map(|(s, n)| noise(s, n));
        let exact = any::<u64>().prop_map(move |s| noise(s, exact.unwrap_or(0)));
        let truncated = (0..valid.len()).prop_map(move |k| valid[..k].to_vec());
        let oversized = (any::<u64>(), 1..=64usize).prop_map(move |(s, n)| [valid, &noise(s, n)].concat());
        prop_oneof![random, exact, truncated, oversized].boxed()
    }

    fn itself(name: &'static str) -> impl Fn(&Path) -> PathBuf {
        move |d| d.join(name)
    }

    fn leak(v: Vec<u8>) -> &'static [u8] {
        Box::leak(v.into_boxed_slice())
    }

    fn scan_bytes(points: usize) -> Vec<u8> {
        (0..points * 4)
            .flat_map(|i| (i as f32 * 0.25 + 1.0).to_le_bytes())
            .collect()
    }

    static SCAN: LazyLock<&[u8]> = LazyLock::new(|| leak(scan_bytes(40)));
    static POINT_LABELS: LazyLock<&[u8]> = LazyLock::new(|| {
        leak(
            (0..40u32)
                .flat_map(|i| ((i % 20) | (i << 16)).to_le_bytes())
                .collect(),
        )
    });
    static BITS: LazyLock<&[u8]> = LazyLock::new(|| leak(noise(7, BITS_BYTES)));
    static VOXEL_LABELS: LazyLock<&[u8]> = LazyLock::new(|| {
        leak(
            (0..LABEL_BYTES / 2)
                .flat_map(|i| ((i % 29) as u16).to_le_bytes())
                .collect(),
        )
    });
    static POSES: LazyLock<&[u8]> = LazyLock::new(|| {
        leak(
            b"1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0.5 0 1 0 0.01 0 0 1 -0.2\n1 0 0 1.25 0 1 0 0 0 0 1 0\n"
                .to_vec(),
        )
    });
    static CALIB: LazyLock<&[u8]> =
        LazyLock::new(|| leak(calib_text(&Calib::with_tr(Calib::nominal_tr())).into_bytes()));
    static TIMES: LazyLock<&[u8]> =
        LazyLock::new(|| leak(b"0.000000e+00\n1.037359e-01\n2.072582e-01\n".to_vec()));
    static DATASET_TOML: LazyLock<&[u8]> = LazyLock::new(|| {
        leak(
            toml::to_string(&DatasetConfig::official(DatasetKind::SemanticPoss))
                .unwrap()
                .into_bytes(),
        )
    });
    static TAG: LazyLock<&[u8]> =
        LazyLock::new(|| leak((0..TAG_BYTES).map(|i| (i % 3 == 0) as u8).collect()));
    static LABEL_MAP_TOML: &[u8] = include_bytes!("../data/semantic-kitti.toml");
    static SYNTH_TOML: &[u8] = include_bytes!("../../../configs/synth.toml");
    static VOXELIZE_TOML: &[u8] = include_bytes!("../../../configs/voxelize-semantickitti.toml");

    fn records16(n: usize) -> Option<bool> {
        Some(n.is_multiple_of(16))
    }
    fn records4(n: usize) -> Option<bool> {
        Some(n.is_multiple_of(4))
    }
    /// A scan's content can be refused too (empty, all NaN), so only its size rule binds.
    fn scan_size(n: usize) -> Option<bool> {
        (!n.is_multiple_of(16)).then_some(false)
    }
    fn bits_size(n: usize) -> Option<bool> {
        Some(n == BITS_BYTES)
    }
    fn labels_size(n: usize) -> Option<bool> {
        Some(n == LABEL_BYTES)
    }
    /// A tag's bytes must be 0 or 1 too.
    fn tag_size(n: usize) -> Option<bool> {
        (n != TAG_BYTES).then_some(false)
    }
    fn text(_: usize) -> Option<bool> {
        None
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(CASES))]

        #[test]
        fn scan(bytes in inputs(*SCAN, 200, Some(16 * 3))) {
            let file = ("velodyne/000000.bin", &bytes[..]);
            check("read_scan", file, &[], scan_size, itself(file.0), |p| read_scan(p))?;
            check("read_scan_xyz", file, &[], records16, itself(file.0), |p| read_scan_xyz(p))?;
            check("FrameInput::read", file, &[], scan_size, itself(file.0), |p| FrameInput::read(p))?;
        }

        #[test]
        fn point_labels(bytes in inputs(*POINT_LABELS, 200, Some(160))) {
            let file = ("labels/000000.label", &bytes[..]);
            check("read_point_labels", file, &[], records4, itself(file.0), |p| read_point_labels(p))?;
            // Beside a valid 40-point scan only 40 labels pass.
            let scan = ("velodyne/000000.bin", *SCAN);
            check("read_labelled_scan", file, &[scan], |n| (n != 160).then_some(false), itself(file.0),
                |p| read_labelled_scan(p.parent().unwrap().parent().unwrap().join(scan.0), p))?;
        }

        #[test]
        fn voxel_bits(bytes in inputs(*BITS, 1024, Some(BITS_BYTES))) {
            for name in ["voxels/000000.bin", "voxels/000000.invalid", "voxels/000000.occluded"] {
                check("read_voxel_bits", (name, &bytes), &[], bits_size, itself(name), |p| read_voxel_bits(p))?;
            }
            let file = ("voxels/000000.bin", &bytes[..]);
            check("FrameInput::read", file, &[], bits_size, itself(file.0), |p| FrameInput::read(p))?;
        }

        #[test]
        fn voxel_labels(bytes in inputs(*VOXEL_LABELS, 1024, Some(LABEL_BYTES))) {
            let file = ("voxels/000000.label", &bytes[..]);
            check("read_voxel_labels", file, &[], labels_size, itself(file.0), |p| read_voxel_labels(p))?;
        }

        #[test]
        fn voxel_frame(bytes in inputs(*BITS, 1024, Some(BITS_BYTES)), which in 0..3usize) {
            // One of the frame's files is the input, the others valid.
            let all = [("voxels/000000.bin", *BITS), ("voxels/000000.invalid", *BITS),
                       ("voxels/000000.label", *VOXEL_LABELS)];
            let (name, rule): (&str, SizeRule) = match which {
                0 => (all[0].0, bits_size),
                1 => (all[1].0, bits_size),
                _ => (all[2].0, labels_size),
            };
            let beside: Vec<_> = all.iter().copied().filter(|f| f.0 != name).collect();
            check("VoxelFrame::read", (name, &bytes), &beside, rule, |d| d.to_path_buf(),
                |d| VoxelFrame::read(d, 0))?;
        }

        #[test]
        fn poses_calib_times(poses in inputs(*POSES, 300, None), calib in inputs(*CALIB, 300, None),
                             times in inputs(*TIMES, 100, None)) {
            let (p, c) = (("poses.txt", &poses[..]), ("calib.txt", &calib[..]));
            check("read_poses", p, &[], text, itself(p.0), |p| read_poses(p))?;
            check("read_calib", c, &[], text, itself(c.0), |p| read_calib(p))?;
            check("read_times", ("times.txt", &times), &[], text, itself("times.txt"), |p| read_times(p))?;
            // The voxelizer's reader of both files, each bad one beside a valid other.
            let here = |d: &Path| d.to_path_buf();
            check("SequencePoses::read", p, &[("calib.txt", *CALIB)], text, here, |p| SequencePoses::read(p))?;
            check("SequencePoses::read", c, &[("poses.txt", *POSES)], text, here, |p| SequencePoses::read(p))?;
        }

        #[test]
        fn configs(dataset in inputs(*DATASET_TOML, 300, None), map in inputs(LABEL_MAP_TOML, 300, None),
                   synth in inputs(SYNTH_TOML, 300, None), vox in inputs(VOXELIZE_TOML, 300, None)) {
            let d = ("lode-dataset.toml", &dataset[..]);
            check("DatasetConfig::load", d, &[], text, itself(d.0), |p| DatasetConfig::load(p))?;
            // A valid configuration beside an empty `sequences/` opens.
            check("DatasetIndex::open", d, &[("sequences/README", b"")], text, |r| r.to_path_buf(), |p| DatasetIndex::open(p))?;
            // The label map parser takes text; a file that is not UTF-8 never reaches it.
            check("LabelMap::from_toml", ("labels.toml", &map), &[], text, itself("labels.toml"),
                |p| match std::fs::read_to_string(p) {
                    Ok(t) => LabelMap::from_toml(p, &t).map(|_| ()),
                    Err(_) => Ok(()),
                })?;
            check("SynthConfig::load", ("synth.toml", &synth), &[], text, itself("synth.toml"), |p| SynthConfig::load(p))?;
            check("VoxelizeConfig::load", ("voxelize.toml", &vox), &[], text, itself("voxelize.toml"), |p| VoxelizeConfig::load(p))?;
        }

        #[test]
        fn poss_tag(bytes in inputs(*TAG, 1024, Some(TAG_BYTES))) {
            let file = ("tag/000000.tag", &bytes[..]);
            check("read_tag", file, &[], tag_size, itself(file.0), |p| read_tag(p))?;
        }
    }
}
