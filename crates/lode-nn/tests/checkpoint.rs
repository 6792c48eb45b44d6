//! Checkpoints round-trip every parameter and buffer, and refuse a mismatched model.

use candle_core::Device;
use lode_nn::{Checkpoint, CheckpointError, UNet, UNetConfig, save_checkpoint};

fn cfg(seed: u64) -> UNetConfig {
    UNetConfig {
        channels: vec![4, 8],
        res_blocks: 1,
        prune: vec![true],
        embedding_hidden: vec![],
        embedding_dim: 8,
        seed,
        ..UNetConfig::default()
    }
}

fn json(c: &UNetConfig) -> String {
    serde_json::to_string(c).unwrap()
}

#[test]
fn round_trip_and_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    let a = UNet::new(cfg(1), &Device::Cpu).unwrap();
    // Make a buffer non-default so that buffers are checked too.
    {
        let (_, b) = &a.params().buffers()[0];
        let mut g = b.lock().unwrap();
        *g = (&*g + 0.25).unwrap();
    }
    save_checkpoint(&path, a.params(), &json(a.config()), &[("step", "42".into())]).unwrap();

    // Same architecture, another seed: the weights differ until loaded. The seed is part of
    // the configuration, so compare with the saved one.
    let b = UNet::new(cfg(2), &Device::Cpu).unwrap();
    let ck = Checkpoint::read(&path).unwrap();
    assert_eq!(ck.extra("step"), Some("42"));
    ck.load_into(b.params(), &json(a.config()), &Device::Cpu).unwrap();
    for ((na, va), (nb, vb)) in a.params().vars().iter().zip(b.params().vars()) {
        assert_eq!(na, nb);
        let d = (va.as_tensor() - vb.as_tensor())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(d, 0.0, "{na}");
    }
    for ((_, ba), (_, bb)) in a.params().buffers().iter().zip(b.params().buffers()) {
        let (ta, tb) = (ba.lock().unwrap().clone(), bb.lock().unwrap().clone());
        assert_eq!(ta.to_vec1::<f32>().unwrap(), tb.to_vec1::<f32>().unwrap());
    }

    // Another architecture is refused with both configurations in the message.
    let mut other = cfg(1);
    other.embedding_dim = 16;
    let c = UNet::new(other.clone(), &Device::Cpu).unwrap();
    let e = ck.load_into(c.params(), &json(&other), &Device::Cpu).unwrap_err();
    assert!(matches!(e, CheckpointError::ConfigMismatch { .. }), "{e}");
    assert!(
        e.to_string().contains("model.safetensors") && e.to_string().contains("\"embedding_dim\":16"),
        "{e}"
    );

    // Garbage and truncated files are refused.
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"not a checkpoint").unwrap();
    assert!(matches!(
        Checkpoint::read(&bad).unwrap_err(),
        CheckpointError::Format { .. }
    ));
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let e = Checkpoint::read(&bad).and_then(|c| c.load_into(b.params(), &json(a.config()), &Device::Cpu));
    assert!(e.is_err());
    assert!(matches!(
        Checkpoint::read(dir.path().join("missing")).unwrap_err(),
        CheckpointError::Io { .. }
    ));
}
