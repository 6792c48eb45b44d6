//! Carving the space a scan saw empty out of a completion (`--carve`, `--no-carve`, the
//! checkpoint's operating point): on real frames with the shipped model, the carved prediction
//! is exactly the uncarved one less the voxels the scan's rays crossed, and the operating point
//! written by `lode eval --save-operating-point` is what `lode eval` and `lode complete` use.

use std::path::Path;

use lode_e2e::{kitti_proxy, lode, lode_ok, workspace_root};
use lode_geom::{Carving, VoxelGrid, seen_free};
use serde_json::Value;

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

fn eval_json(args: &[&str]) -> Value {
    let out = lode_ok(args);
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"))
}

#[test]
fn carving_removes_exactly_the_seen_free_voxels() {
    let Some(proxy) = kitti_proxy() else { return };
    let d = tempfile::tempdir().unwrap();
    // A copy of the shipped model: --save-operating-point rewrites it.
    let ck = d.path().join("model.safetensors");
    std::fs::copy(workspace_root().join("models/lode-cpu-small.safetensors"), &ck).unwrap();
    let (ck_s, data) = (s(&ck), s(&proxy));
    let plot = s(&d.path().join("iou.png"));
    let base = [
        "eval",
        "--checkpoint",
        &ck_s,
        "--data",
        &data,
        "--limit",
        "1",
        "--thresholds",
        "0.01",
        "--plot",
        &plot,
        "--json",
    ];
    let run = |extra: &[&str], preds: &Path| {
        let mut a: Vec<&str> = base.to_vec();
        a.extend_from_slice(extra);
        let p = s(preds);
        a.extend_from_slice(&["--write-predictions", &p]);
        eval_json(&a)
    };
    let plain = run(&["--no-carve"], &d.path().join("plain"));
    let carved = run(&["--carve"], &d.path().join("carved"));
    assert!(plain["carving"].is_null());
    assert_eq!(carved["carving"]["min_margin"], 1.0);
    let iou = |v: &Value| v["thresholds"][0]["iou"].as_f64().unwrap();
    let precision = |v: &Value| v["thresholds"][0]["precision"].as_f64().unwrap();
    assert!(precision(&carved) > precision(&plain), "{carved} {plain}");

    let g = VoxelGrid::SEMANTIC_KITTI;
    let mut frames = 0;
    let mut removed = 0usize;
    for seq in std::fs::read_dir(d.path().join("plain/sequences")).unwrap() {
        let seq = seq.unwrap().path();
        let name = seq.file_name().unwrap().to_owned();
        for f in std::fs::read_dir(seq.join("predictions")).unwrap() {
            let f = f.unwrap().path();
            let stem = f.file_stem().unwrap().to_str().unwrap().to_string();
            let p0 = lode_data::read_voxel_labels(&f).unwrap();
            let p1 = lode_data::read_voxel_labels(
                d.path()
                    .join("carved/sequences")
                    .join(&name)
                    .join("predictions")
                    .join(format!("{stem}.label")),
            )
            .unwrap();
            let input = lode_data::read_voxel_bits(
                proxy
                    .join("sequences")
                    .join(&name)
                    .join("voxels")
                    .join(format!("{stem}.bin")),
            )
            .unwrap();
            let free = seen_free(&g, &input, [0.0; 3], &Carving::DEFAULT);
            for k in 0..g.len() {
                let want = if free[k] { 0 } else { p0[k] };
                assert_eq!(p1[k], want, "frame {stem} voxel {:?}", g.unlinear(k));
                removed += usize::from(p0[k] != 0 && free[k]);
            }
            frames += 1;
        }
    }
    assert_eq!(frames, 1);
    assert!(removed > 1000, "carving removed only {removed} voxels");

    // The operating point: written into the checkpoint, then the default of eval and complete.
    let mut a: Vec<&str> = base.to_vec();
    a.extend_from_slice(&["--carve", "--save-operating-point"]);
    lode_ok(&a);
    let by_default = eval_json(&base);
    assert_eq!(by_default["carving"], carved["carving"]);
    assert_eq!(iou(&by_default), iou(&carved));
    // The tensors are unchanged by the rewrite.
    let mut a: Vec<&str> = base.to_vec();
    a.push("--no-carve");
    assert_eq!(iou(&eval_json(&a)), iou(&plain));
    let input = proxy.join("sequences/00/voxels/000000.bin");
    let out = lode(&[
        "complete",
        &s(&input),
        "--checkpoint",
        &ck_s,
        "--out",
        &s(&d.path().join("c")),
    ]);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("at v_th 0.01 (the checkpoint's), the space the scan saw empty carved out (1,0.1)"),
        "{log}"
    );

    // Bad input: a carving out of range, and a checkpoint whose metadata is not MIN,REL.
    let out = lode(&[
        "complete",
        &s(&input),
        "--checkpoint",
        &ck_s,
        "--out",
        &s(&d.path().join("e")),
        "--carve",
        "1,2",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("[0, 1)"));
    let mut bytes = std::fs::read(&ck).unwrap();
    let at = bytes
        .windows(22)
        .position(|w| w == br#""lode.carving":"1,0.1""#.as_slice())
        .expect("carving in the header");
    bytes[at + 16] = b'x';
    std::fs::write(&ck, &bytes).unwrap();
    let out = lode(&[
        "complete",
        &s(&input),
        "--checkpoint",
        &ck_s,
        "--out",
        &s(&d.path().join("f")),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("model.safetensors") && err.contains("not a number"),
        "{err}"
    );
}
