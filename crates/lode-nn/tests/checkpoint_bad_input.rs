//! `Checkpoint::read` (and loading what it accepts) against random bytes, truncations of a
//! valid checkpoint and a valid checkpoint with bytes appended: it returns without a panic,
//! refuses every file that is not exactly a checkpoint, names the file in its error, and
//! writes nothing. The property test of the readers of `lode-data` (its
//! `tests/bad_input.rs`) is the same check for the dataset formats.

use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::LazyLock;

use candle_core::Device;
use lode_nn::{Checkpoint, UNet, UNetConfig, save_checkpoint};
use proptest::prelude::*;
use proptest::test_runner::TestCaseError;
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cfg() -> UNetConfig {
    UNetConfig {
        channels: vec![4, 8],
        res_blocks: 1,
        prune: vec![true],
        embedding_hidden: vec![],
        embedding_dim: 8,
        seed: 1,
        ..UNetConfig::default()
    }
}

fn config_json() -> String {
    serde_json::to_string(&cfg()).unwrap()
}

/// A valid checkpoint of a small U-Net, as bytes.
static VALID: LazyLock<Vec<u8>> = LazyLock::new(|| {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    let net = UNet::new(cfg(), &Device::Cpu).unwrap();
    save_checkpoint(&path, net.params(), &config_json(), &[("step", "3".into())]).unwrap();
    std::fs::read(&path).unwrap()
});

fn noise(seed: u64, len: usize) -> Vec<u8> {
    let mut v = vec![0u8; len];
    ChaCha8Rng::seed_from_u64(seed).fill_bytes(&mut v);
    v
}

fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let bytes = std::fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect()
}

/// What the bytes are, so the test knows which must be refused.
#[derive(Debug, Clone)]
enum Input {
    /// Random bytes, their first eight the header length of a plausible size or random.
    Random(Vec<u8>),
    /// The valid file cut short.
    Truncated(usize),
    /// The valid file with bytes appended.
    Oversized(Vec<u8>),
}

fn inputs() -> impl Strategy<Value = Input> {
    let len = VALID.len();
    prop_oneof![
        (any::<u64>(), 0..2048usize, any::<bool>()).prop_map(|(s, n, plausible)| {
            let mut v = noise(s, n);
            if plausible && v.len() >= 8 {
                // A header length inside the file, so the parser gets to the JSON.
                let h = (s as usize % (v.len() - 7)) as u64;
                v[..8].copy_from_slice(&h.to_le_bytes());
            }
            Input::Random(v)
        }),
        (0..len).prop_map(Input::Truncated),
        (any::<u64>(), 1..=64usize).prop_map(|(s, n)| Input::Oversized(noise(s, n))),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn checkpoint_read_refuses_bad_files(input in inputs()) {
        let bytes = match &input {
            Input::Random(v) => v.clone(),
            Input::Truncated(k) => VALID[..*k].to_vec(),
            Input::Oversized(t) => [&VALID[..], t].concat(),
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.safetensors");
        std::fs::write(&path, &bytes).unwrap();
        let before = snapshot(dir.path());
        let got = catch_unwind(AssertUnwindSafe(|| {
            Checkpoint::read(&path).and_then(|ck| {
                let net = UNet::new(cfg(), &Device::Cpu).unwrap();
                ck.load_into(net.params(), &config_json(), &Device::Cpu)
            })
        }));
        let Ok(got) = got else {
            return Err(TestCaseError::fail(format!("Checkpoint::read panicked on {} bytes", bytes.len())));
        };
        prop_assert_eq!(&snapshot(dir.path()), &before, "reading wrote into the directory");
        match got {
            Ok(()) => prop_assert!(
                matches!(input, Input::Random(_)),
                "accepted a {}-byte file that is not the {}-byte checkpoint",
                bytes.len(),
                VALID.len()
            ),
            Err(e) => {
                let shown = path.display().to_string();
                prop_assert!(e.to_string().contains(&shown), "{} does not name {}", e, shown);
            }
        }
    }
}
