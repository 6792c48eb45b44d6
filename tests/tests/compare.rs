//! `lode compare`: the table of several `lode eval --json` results, and its refusals.

use lode_e2e::{lode, lode_ok};

/// A `lode eval --json` document (its whole schema: `lode compare` refuses anything else).
fn eval_json(input: f64, ious: &[f64]) -> String {
    let th = [0.015, 0.01, 0.004];
    let rows: Vec<String> = th
        .iter()
        .zip(ious)
        .map(|(t, i)| {
            format!(
                r#"{{"threshold": {t}, "iou": {i}, "precision": 0.5, "recall": 0.5, "true_positive": 10, "false_positive": 10, "false_negative": 10}}"#
            )
        })
        .collect();
    format!(
        r#"{{"frames": 3, "best_threshold": 0.01, "carving": null, "sequences": ["08"], "input": {{"iou": {input}, "precision": 1.0, "recall": {input}}}, "thresholds": [{}]}}"#,
        rows.join(",")
    )
}

#[test]
fn compare_tabulates_methods_and_refuses_mismatched_runs() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.json");
    let b = d.path().join("b.json");
    let c = d.path().join("c.json");
    std::fs::write(&a, eval_json(0.2, &[0.30, 0.41, 0.35])).unwrap();
    std::fs::write(&b, eval_json(0.2, &[0.25, 0.22, 0.28])).unwrap();
    std::fs::write(&c, eval_json(0.3, &[0.25, 0.22, 0.28])).unwrap();
    let png = d.path().join("iou.png");
    let out = lode_ok(&[
        "compare",
        &format!("LODE={}", a.display()),
        &format!("SIREN={}", b.display()),
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert!(out.contains("| Input | - | - | - | 20.0 |"), "{out}");
    assert!(out.contains("| LODE | 30.0 | **41.0** | 35.0 | 41.0 |"), "{out}");
    assert!(out.contains("| SIREN | 25.0 | 22.0 | **28.0** | 28.0 |"), "{out}");
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    // Different frames (another input IoU) and a malformed argument are refused.
    let o = lode(&[
        "compare",
        &format!("A={}", a.display()),
        &format!("C={}", c.display()),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("same frames"));
    let o = lode(&["compare", a.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("NAME=FILE"));
    // Not `lode eval --json`'s schema (a key it does not have): refused, naming the file.
    let odd = d.path().join("odd.json");
    std::fs::write(
        &odd,
        eval_json(0.2, &[0.3, 0.3, 0.3]).replacen("\"frames\"", "\"frame_count\"", 1),
    )
    .unwrap();
    let o = lode(&[
        "compare",
        &format!("A={}", a.display()),
        &format!("X={}", odd.display()),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("odd.json") && err.contains("not the JSON of `lode eval --json`"),
        "{err}"
    );

    // A semantic model adds the mIoU and per-class table; the geometry-only method has no row.
    let sem = d.path().join("sem.json");
    let text = eval_json(0.2, &[0.31, 0.40, 0.33]);
    let text = format!(
        r#"{}, "semantic": {{"miou": 0.125, "miou_per_threshold": [{{"threshold": 0.01, "miou": 0.125}}], "class_iou": [{{"class": 1, "name": "car", "iou": 0.2}}, {{"class": 2, "name": "road", "iou": 0.05}}]}}}}"#,
        &text[..text.len() - 1]
    );
    std::fs::write(&sem, text).unwrap();
    let out = lode_ok(&[
        "compare",
        &format!("LODE={}", a.display()),
        &format!("LODE-B={}", sem.display()),
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert!(out.contains("| method | mIoU | car | road |"), "{out}");
    assert!(out.contains("| LODE-B | 12.5 | 20.0 | 5.0 |"), "{out}");
    assert!(!out.contains("| LODE | 12.5"), "{out}");
}
