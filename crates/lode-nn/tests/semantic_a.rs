//! Extension A (`[model.semantic] mode = "a"`): the 3D pixel shuffle against an index-by-index
//! reference, the dense SSC decoder's gradients by central finite differences on a tiny grid,
//! the 1-NN labelling against brute force, the configuration's validation errors, the
//! two-stage schedule, and a small model that overfits one frame's semantics.

use std::sync::Arc;

use candle_core::{Device, Tensor, Var};
use lode_data::TrainingSample;
use lode_nn::{
    Adam, AdamConfig, ExtAConfig, Lode, LodeBatch, LodeConfig, MlpConfig, Params, SemanticConfig,
    SemanticMode, SparseTensor, SscDecoder, TrainConfig, TrainStage, UNetConfig, full_set, nearest_class,
    pixel_shuffle_3d,
};
use lode_sparse::CoordSet;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn pixel_shuffle_matches_an_index_reference() {
    let (b, dims, c) = (2, [3usize, 2, 4], 3);
    let n = b * dims.iter().product::<usize>();
    let x: Vec<f32> = (0..n * 8 * c).map(|i| i as f32).collect();
    let t = Tensor::from_vec(x.clone(), (n, 8 * c), &Device::Cpu).unwrap();
    let y = values(&pixel_shuffle_3d(&t, b, dims, c).unwrap());
    let fine = dims.map(|d| 2 * d);
    assert_eq!(y.len(), n * 8 * c);
    for bb in 0..b {
        for fx in 0..fine[0] {
            for fy in 0..fine[1] {
                for fz in 0..fine[2] {
                    let o = ((bb * fine[0] + fx) * fine[1] + fy) * fine[2] + fz;
                    let i = ((bb * dims[0] + fx / 2) * dims[1] + fy / 2) * dims[2] + fz / 2;
                    for ch in 0..c {
                        let sub = 4 * (fx % 2) + 2 * (fy % 2) + fz % 2;
                        assert_eq!(y[o * c + ch], x[i * 8 * c + 8 * ch + sub], "out {o} ch {ch}");
                    }
                }
            }
        }
    }
    // Wrong shapes are errors.
    assert!(pixel_shuffle_3d(&t, b, dims, c + 1).is_err());
}

fn tiny_ext_a() -> ExtAConfig {
    ExtAConfig {
        seg_channels: vec![3, 4],
        seg_res_blocks: 1,
        ssc_stem: 2,
        ssc_width: 3,
        ssc_res_blocks: 1,
        dilations: vec![1, 2],
        ssc_head: 4,
        seed: 5,
        ..ExtAConfig::default()
    }
}

/// The decoder keeps only the maps of its full grid between calls: a new input set each call
/// (every training step) adds none, and the logits are the same as from a fresh decoder's
/// first call. (Keeping each input's map grew training by about 280 MB a step.)
#[test]
fn ssc_decoder_keeps_no_map_of_an_input() {
    let dev = Device::Cpu;
    let (classes, dims) = (3, [6usize, 4, 4]);
    let build = || {
        let mut params = Params::new();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        SscDecoder::new(&tiny_ext_a(), classes, dims, &mut params, &mut rng, &dev).unwrap()
    };
    let dec = build();
    let input = |k: i32| {
        let coords: Vec<[i32; 4]> = (0..6)
            .flat_map(|x| (0..4).flat_map(move |y| (0..4).map(move |z| [0, x, y, z])))
            .filter(|c| (c[1] * 7 + c[2] * 3 + c[3] + k) % 3 != 0)
            .collect();
        let set = Arc::new(CoordSet::new(&coords, 1).unwrap());
        let f: Vec<f32> = (0..set.len() * classes)
            .map(|i| ((i as f32 + k as f32) * 0.37).sin())
            .collect();
        let n = set.len();
        SparseTensor::new(set, Tensor::from_vec(f, (n, classes), &dev).unwrap()).unwrap()
    };
    dec.forward(&input(0), 1, false).unwrap();
    let kept = dec.kept_maps();
    assert!(kept > 0, "the full grid's maps are kept");
    for k in 1..4 {
        let y = dec.forward(&input(k), 1, false).unwrap();
        assert_eq!(dec.kept_maps(), kept, "call {k} kept a map of its input");
        let fresh = build().forward(&input(k), 1, false).unwrap();
        assert_eq!(values(&y), values(&fresh), "call {k}");
    }
}

#[test]
fn ssc_decoder_gradients_match_finite_differences() {
    // A 6 x 4 x 4 grid (half: 3 x 2 x 2), 3 classes, batch norm in training mode: the
    // gradient of <logits, R> with respect to the input scores and to parameters of every
    // kind of layer (full-resolution, strided, residual with projection, dilated, 1x1 heads).
    let dev = Device::Cpu;
    let (classes, dims) = (3, [6usize, 4, 4]);
    let mut params = Params::new();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let dec = SscDecoder::new(&tiny_ext_a(), classes, dims, &mut params, &mut rng, &dev).unwrap();
    let mut r = ChaCha8Rng::seed_from_u64(7);
    let coords: Vec<[i32; 4]> = (0..6)
        .flat_map(|x| (0..4).flat_map(move |y| (0..4).map(move |z| [0, x, y, z])))
        .filter(|c| (c[1] * 7 + c[2] * 3 + c[3]) % 3 != 0)
        .collect();
    let set = Arc::new(CoordSet::new(&coords, 1).unwrap());
    let x0: Vec<f32> = (0..set.len() * classes)
        .map(|_| r.random_range(-1.0..1.0))
        .collect();
    let xv = Var::from_tensor(&Tensor::from_vec(x0.clone(), (set.len(), classes), &dev).unwrap()).unwrap();
    let n = dims.iter().product::<usize>();
    let rr = Tensor::from_vec(
        (0..n * classes)
            .map(|_| r.random_range(-1.0f32..1.0))
            .collect::<Vec<_>>(),
        (n, classes),
        &dev,
    )
    .unwrap();
    let loss = |x: &Tensor| -> Tensor {
        let s = SparseTensor::new(set.clone(), x.clone()).unwrap();
        let y = dec.forward(&s, 1, true).unwrap();
        assert_eq!(y.dims(), [n, classes]);
        (y * &rr).unwrap().sum_all().unwrap()
    };
    let l = loss(xv.as_tensor());
    let grads = l.backward().unwrap();
    let eval = |x: &Tensor| loss(x).to_scalar::<f32>().unwrap() as f64;
    // Small steps: ReLU kinks and the batch statistics of a 96-voxel grid make the loss
    // curve within 5e-3 (measured: steps of 5e-3 miss by up to 2x where 2e-4 agree to 1 %).
    let eps = 3e-4f32;
    let check = |what: &str, fd: f64, g: f32, scale: f32| {
        assert!(
            (fd - g as f64).abs() <= 0.03 * scale as f64 + 0.03 * fd.abs(),
            "{what}: finite difference {fd} vs backward {g}"
        );
    };
    // The input scores.
    let gx = values(grads.get(xv.as_tensor()).unwrap());
    let scale = gx.iter().fold(1e-2f32, |a, v| a.max(v.abs()));
    for _ in 0..6 {
        let i = r.random_range(0..x0.len());
        let shifted = |d: f32| {
            let mut v = x0.clone();
            v[i] += d;
            Tensor::from_vec(v, (set.len(), classes), &dev).unwrap()
        };
        let fd = (eval(&shifted(eps)) - eval(&shifted(-eps))) / (2.0 * eps as f64);
        check(&format!("input[{i}]"), fd, gx[i], scale);
    }
    // Parameters of every layer kind.
    let wanted = [
        "ssc.conv.0.conv.weight",
        "ssc.conv.2.conv.weight",
        "ssc.res.0.proj.weight",
        "ssc.res.1.b.conv.weight",
        "ssc.dil.1.a.conv.weight",
        "ssc.dil.0.b.bn.weight",
        "ssc.fuse.weight",
        "ssc.logits.bias",
        "ssc.up.weight",
    ];
    for name in wanted {
        let var = &params
            .vars()
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no parameter {name}"))
            .1;
        let g = values(
            grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("no gradient for {name}")),
        );
        let base = values(var.as_tensor());
        let scale = g.iter().fold(1e-2f32, |a, v| a.max(v.abs()));
        for _ in 0..3 {
            let i = r.random_range(0..base.len());
            let set_to = |d: f32| {
                let mut v = base.clone();
                v[i] += d;
                var.set(&Tensor::from_vec(v, var.shape(), &dev).unwrap()).unwrap();
            };
            set_to(eps);
            let lp = eval(xv.as_tensor());
            set_to(-eps);
            let lm = eval(xv.as_tensor());
            set_to(0.0);
            check(
                &format!("{name}[{i}]"),
                (lp - lm) / (2.0 * eps as f64),
                g[i],
                scale,
            );
        }
    }
}

#[test]
fn nearest_class_matches_brute_force() {
    let dims = [12usize, 10, 6];
    let n: usize = dims.iter().product();
    let mut r = ChaCha8Rng::seed_from_u64(11);
    let ssc: Vec<u8> = (0..n)
        .map(|_| {
            if r.random_bool(0.05) {
                r.random_range(1..5)
            } else {
                0
            }
        })
        .collect();
    let voxels: Vec<u32> = (0..300).map(|_| r.random_range(0..n as u32)).collect();
    let got = nearest_class(&ssc, dims, &voxels);
    let pos = |k: usize| [k / (dims[1] * dims[2]), (k / dims[2]) % dims[1], k % dims[2]].map(|v| v as i64);
    let mut unique = 0;
    for (&k, &c) in voxels.iter().zip(&got) {
        let p = pos(k as usize);
        let d2 = |q: [i64; 3]| (0..3).map(|a| (p[a] - q[a]).pow(2)).sum::<i64>();
        let best = (0..n).filter(|&j| ssc[j] != 0).map(|j| d2(pos(j))).min().unwrap();
        let at_best: Vec<u8> = (0..n)
            .filter(|&j| ssc[j] != 0 && d2(pos(j)) == best)
            .map(|j| ssc[j])
            .collect();
        // The class of one of the nearest non-empty voxels (ties: any of them).
        assert!(at_best.contains(&c), "voxel {k}: class {c}, nearest {at_best:?}");
        if at_best.len() == 1 {
            unique += 1;
        }
    }
    assert!(unique > 100, "{unique}");
    // A voxel that is itself non-empty keeps its class; no non-empty voxel: all empty.
    let own: Vec<u32> = (0..n as u32).filter(|&k| ssc[k as usize] != 0).collect();
    let c = nearest_class(&ssc, dims, &own);
    assert!(own.iter().zip(&c).all(|(&k, &c)| ssc[k as usize] == c));
    assert_eq!(nearest_class(&vec![0; n], dims, &voxels), vec![0; voxels.len()]);
}

fn write_config(dir: &std::path::Path, semantic: &str, unet_in: usize) -> std::path::PathBuf {
    let p = dir.join("a.toml");
    std::fs::write(
        &p,
        format!("[model.unet]\nin_channels = {unet_in}\n[model.semantic]\n{semantic}"),
    )
    .unwrap();
    p
}

#[test]
fn extension_a_configuration_errors_name_the_key() {
    let d = tempfile::tempdir().unwrap();
    let err = |semantic: &str, unet_in: usize| {
        let e = TrainConfig::load(write_config(d.path(), semantic, unet_in)).unwrap_err();
        assert!(matches!(e, lode_nn::NnError::Config { .. }), "{e:?}");
        e.to_string()
    };
    // D_shape reads the class scores: in_channels must be the class count.
    let e = err("mode = \"a\"\n", 1);
    assert!(
        e.contains("a.toml") && e.contains("in_channels = 1") && e.contains("20"),
        "{e}"
    );
    // Unknown keys in the section are rejected, with their name.
    let e = err("mode = \"a\"\n[model.semantic.a]\nssc_widht = 8\n", 20);
    assert!(e.contains("ssc_widht"), "{e}");
    let e = err("mode = \"a\"\n[model.semantic.a]\ndilations = [1, 0]\n", 20);
    assert!(e.contains("dilations"), "{e}");
    let e = err("mode = \"a\"\n[model.semantic.a]\nseg_channels = [8]\n", 20);
    assert!(e.contains("seg_channels"), "{e}");
    let e = err("mode = \"a\"\n[model.semantic.a]\nssc_weight = -1.0\n", 20);
    assert!(e.contains("ssc_weight"), "{e}");
    // The section without mode "a".
    let e = err("mode = \"b\"\n[model.semantic.a]\nssc_width = 8\n", 1);
    assert!(
        e.contains("[model.semantic.a]") && e.contains("mode = \"a\""),
        "{e}"
    );
    let e = err("mode = \"c\"\n", 1);
    assert!(e.contains("mode") && e.contains("c"), "{e}");
    // Odd grid sizes cannot be halved by the decoder.
    let mut c = small_config();
    c.grid_dims = [16, 16, 7];
    let e = Lode::new(c, &Device::Cpu).unwrap_err().to_string();
    assert!(e.contains("grid_dims"), "{e}");
    // A valid section parses, is kept, and a missing one means the reference's networks.
    let c = TrainConfig::load(write_config(
        d.path(),
        "mode = \"a\"\n[model.semantic.a]\nssc_width = 8\npretrain_steps = 3\n",
        20,
    ))
    .unwrap();
    let a = c.model.semantic.a.as_ref().unwrap();
    assert_eq!((a.ssc_width, a.pretrain_steps, a.ssc_stem), (8, 3, 16));
    let c = TrainConfig::load(write_config(d.path(), "mode = \"a\"\n", 20)).unwrap();
    assert!(c.model.semantic.a.is_none());
    assert_eq!(c.model.check_semantic(), Ok(()));
}

/// Classes of the overfitting frame: 1 ground, 2 wall, 3 pole.
const CLASSES: usize = 4;
const DIMS: [usize; 3] = [32, 32, 8];

fn small_config() -> LodeConfig {
    LodeConfig {
        unet: UNetConfig {
            in_channels: CLASSES,
            channels: vec![4, 8, 8],
            res_blocks: 1,
            prune: vec![true, true],
            embedding_hidden: vec![],
            embedding_dim: 8,
            embedding_scale: 4,
            ..UNetConfig::default()
        },
        mlp: MlpConfig {
            embed_dim: 8,
            width: 32,
            hidden_layers: 2,
            omega: 30.0,
            ..MlpConfig::default()
        },
        grid_dims: DIMS,
        semantic: SemanticConfig {
            mode: SemanticMode::A,
            classes: CLASSES,
            weight: 100.0,
            class_weights: vec![],
            a: Some(ExtAConfig {
                seg_channels: vec![8, 16, 16],
                seg_res_blocks: 1,
                ssc_stem: 8,
                ssc_width: 8,
                ssc_res_blocks: 1,
                dilations: vec![1, 2],
                ssc_head: 16,
                seg_weight: 100.0,
                ssc_weight: 100.0,
                pretrain_steps: 0,
                seed: 3,
            }),
        },
        ..LodeConfig::default()
    }
}

/// A street on the 32 x 32 x 8 grid: ground (raw 40, class 1) at z = 1, a wall (raw 50,
/// class 2) along x = 20, a pole (raw 80, class 3); the input every third voxel of them, the
/// wall's far half never seen; raw labels and their classes.
fn frame() -> (Vec<u16>, Vec<bool>, lode_data::LabelMap) {
    let [nx, ny, nz] = DIMS;
    let mut labels = vec![0u16; nx * ny * nz];
    let k = |x: usize, y: usize, z: usize| (x * ny + y) * nz + z;
    for x in 0..nx {
        for y in 0..ny {
            labels[k(x, y, 1)] = 40;
        }
    }
    for y in 4..28 {
        for z in 2..7 {
            labels[k(20, y, z)] = 50;
        }
    }
    for z in 2..8 {
        labels[k(8, 8, z)] = 80;
        labels[k(9, 8, z)] = 80;
    }
    let input: Vec<bool> = (0..labels.len())
        .map(|i| {
            let (x, y) = (i / (ny * nz), (i / nz) % ny);
            labels[i] != 0 && (x + 2 * y + i % nz) % 3 == 0 && !(labels[i] == 50 && y > 16)
        })
        .collect();
    let map = lode_data::LabelMap::from_toml(
        std::path::Path::new("street.toml"),
        "name = \"street\"\nclasses = [\"empty\", \"road\", \"building\", \"pole\"]\n[labels]\n0 = \"unlabeled\"\n40 = \"road\"\n50 = \"building\"\n80 = \"pole\"\n[learning_map]\n0 = 0\n40 = 1\n50 = 2\n80 = 3\n",
    )
    .unwrap();
    (labels, input, map)
}

fn batch(labels: &[u16], input: &[bool], map: &lode_data::LabelMap, seed: u64) -> LodeBatch {
    let [_, ny, nz] = DIMS;
    let h = DIMS[0] as f32 / 2.0;
    let pos = |i: usize| [i / (ny * nz), (i / nz) % ny, i % nz];
    let occupied: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] != 0).collect();
    let empty: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] == 0).collect();
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let mut s = TrainingSample {
        input: (0..labels.len())
            .filter(|&i| input[i])
            .map(|i| pos(i).map(|v| v as i32))
            .collect(),
        ground_truth: occupied.iter().map(|&i| pos(i).map(|v| v as i32)).collect(),
        points: vec![],
        normals: vec![],
        on_surface: vec![],
        labels: vec![],
        label_invalid: vec![],
        label_points: Vec::new(),
        label_point_labels: Vec::new(),
        label_point_invalid: Vec::new(),
        volume_labels: labels.to_vec(),
        volume_invalid: vec![false; labels.len()],
        partial: false,
    };
    for j in 0..600 {
        let (i, on) = if j < 300 {
            (occupied[r.random_range(0..occupied.len())], true)
        } else {
            (empty[r.random_range(0..empty.len())], false)
        };
        s.points
            .push(pos(i).map(|v| lode_data::normalise_index(v as f32, h)));
        s.normals.push(if on { [0.0, 0.0, 1.0] } else { [0.0; 3] });
        s.on_surface.push(on);
        s.labels.push(if on { labels[i] } else { 0 });
        s.label_invalid.push(false);
    }
    let mut b = LodeBatch::from_samples(&[s]).unwrap();
    b.set_classes_on(&map.completion_lut(), DIMS).unwrap();
    b
}

/// mIoU over classes 1.. of a prediction against the targets (255 ignored), the official way.
fn miou(pred: &[u8], target: &[u8]) -> f64 {
    let mut c = [[0u64; CLASSES]; CLASSES];
    for (&p, &t) in pred.iter().zip(target) {
        if t != 255 {
            c[p as usize][t as usize] += 1;
        }
    }
    (1..CLASSES)
        .map(|k| {
            let tp = c[k][k] as f64;
            let fp: u64 = (0..CLASSES).filter(|&j| j != k).map(|j| c[k][j]).sum();
            let fnn: u64 = (0..CLASSES).filter(|&j| j != k).map(|j| c[j][k]).sum();
            tp / (tp + fp as f64 + fnn as f64 + 1e-15)
        })
        .sum::<f64>()
        / (CLASSES - 1) as f64
}

#[test]
fn small_extension_a_model_overfits_one_frame() {
    let dev = Device::Cpu;
    let (labels, input, map) = frame();
    let model = Lode::new(small_config(), &dev).unwrap();
    assert!(model.is_semantic() && model.label_head().is_none());
    let b = batch(&labels, &input, &map, 0);
    let target = b.ssc_classes.clone().unwrap();
    assert_eq!(target.len(), DIMS.iter().product::<usize>());
    // The reference's class weights from this frame's counts, as `lode train` sets them.
    let mut counts = vec![0u64; CLASSES];
    target.iter().for_each(|&c| counts[c as usize] += 1);
    model
        .set_class_weights(&lode_nn::class_weights_from_counts(&counts))
        .unwrap();
    let input_classes = b.input_classes.as_ref().unwrap();
    assert_eq!(input_classes.len(), b.input.len());
    assert!(input_classes.iter().all(|&c| (1..4).contains(&c)));
    // The SSC's mIoU and the 1-NN classes of the ground-truth voxels.
    let occupied: Vec<u32> = (0..labels.len() as u32)
        .filter(|&k| labels[k as usize] != 0)
        .collect();
    let scores = |m: &Lode| {
        let enc = m.encode(&b.input).unwrap();
        let ssc = enc.ssc.clone().unwrap();
        let nn = m.classes_at_voxels(&enc, &occupied).unwrap().unwrap();
        let gt: Vec<u8> = occupied.iter().map(|&k| target[k as usize]).collect();
        (miou(&ssc, &target), miou(&nn, &gt))
    };
    // A constant-class prediction: every ground-truth voxel the most common class (ground).
    let constant = miou(
        &vec![1; occupied.len()],
        &occupied.iter().map(|&k| target[k as usize]).collect::<Vec<_>>(),
    );
    let vars: Vec<Var> = model.params().vars().iter().map(|(_, v)| v.clone()).collect();
    let mut opt = Adam::new(
        vars,
        &AdamConfig {
            lr: 1e-2,
            ..AdamConfig::default()
        },
    )
    .unwrap();
    let first = model.losses(&b, true).unwrap();
    let (seg0, ssc0) = (
        first.seg.unwrap().to_scalar::<f32>().unwrap(),
        first.ssc.unwrap().to_scalar::<f32>().unwrap(),
    );
    let mut last = (0.0, 0.0);
    // 250 steps (about 10 s): at 120 the two-voxel pole is still missed (measured).
    for step in 0..250 {
        let l = model.losses(&batch(&labels, &input, &map, step), true).unwrap();
        last = (
            l.seg.as_ref().unwrap().to_scalar::<f32>().unwrap(),
            l.ssc.as_ref().unwrap().to_scalar::<f32>().unwrap(),
        );
        opt.step(&l.total.backward().unwrap()).unwrap();
    }
    let (ssc_miou, nn_miou) = scores(&model);
    assert!(
        last.0 < 0.3 * seg0 && last.1 < 0.3 * ssc0,
        "seg {seg0} -> {}, ssc {ssc0} -> {}",
        last.0,
        last.1
    );
    assert!(ssc_miou > 0.8, "SSC mIoU {ssc_miou}");
    assert!(
        nn_miou > constant + 0.4,
        "1-NN mIoU {nn_miou} vs constant {constant}"
    );
}

#[test]
fn pretrain_stage_trains_only_the_segmentation_and_ssc() {
    let dev = Device::Cpu;
    let (labels, input, map) = frame();
    let mut cfg = small_config();
    cfg.semantic.a.as_mut().unwrap().pretrain_steps = 2;
    let model = Lode::new(cfg, &dev).unwrap();
    assert_eq!(model.stage_at(1), TrainStage::SscPretrain);
    assert_eq!(model.stage_at(2), TrainStage::Full);
    let b = batch(&labels, &input, &map, 0);
    let l = model.losses_stage(&b, true, TrainStage::SscPretrain).unwrap();
    let grads = l.total.backward().unwrap();
    for (name, v) in model.params().vars() {
        let has = grads.get(v.as_tensor()).is_some();
        let ext_a = name.starts_with("seg.") || name.starts_with("ssc.");
        assert_eq!(has, ext_a, "{name}: gradient {has}");
    }
    let full = model.losses_stage(&b, true, TrainStage::Full).unwrap();
    let grads = full.total.backward().unwrap();
    assert!(
        model
            .params()
            .vars()
            .iter()
            .all(|(_, v)| grads.get(v.as_tensor()).is_some())
    );
    // The full stage's total is LODE's plus the two weighted cross-entropies (100 each).
    let lode_part = ((&full.prune * 100.0).unwrap() + &full.sdf.total).unwrap();
    let ce = (full.seg.as_ref().unwrap() + full.ssc.as_ref().unwrap()).unwrap();
    let want = (lode_part + (ce * 100.0).unwrap()).unwrap();
    let (t, w) = (
        full.total.to_scalar::<f32>().unwrap(),
        want.to_scalar::<f32>().unwrap(),
    );
    assert!((t - w).abs() <= 1e-4 * w.abs(), "{t} vs {w}");
    // A batch without the frames' volumes is an error, not a silent LODE-only step.
    let mut bare = b.clone();
    bare.ssc_classes = None;
    assert!(model.losses(&bare, true).is_err());
    // The full grid the decoder runs on.
    let s = full_set(2, [2, 2, 2]).unwrap();
    assert_eq!(s.len(), 16);
    assert_eq!(s.coord(9), [1, 0, 0, 1]);
}

#[test]
fn checkpoint_round_trip_keeps_extension_a() {
    let dev = Device::Cpu;
    let (labels, input, map) = frame();
    let model = Lode::new(small_config(), &dev).unwrap();
    let b = batch(&labels, &input, &map, 0);
    // One training step moves the weights and the batch-norm statistics off their start.
    let vars: Vec<Var> = model.params().vars().iter().map(|(_, v)| v.clone()).collect();
    let mut opt = Adam::new(vars, &AdamConfig::default()).unwrap();
    opt.step(&model.losses(&b, true).unwrap().total.backward().unwrap())
        .unwrap();
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("a.safetensors");
    lode_nn::save_checkpoint(&path, model.params(), &model.config_json(), &[]).unwrap();
    let loaded = lode_nn::load_model(&path, &dev).unwrap();
    assert_eq!(loaded.config(), model.config());
    assert!(
        loaded
            .params()
            .vars()
            .iter()
            .any(|(n, _)| n.starts_with("ssc.dil."))
    );
    let (seg_a, ssc_a) = model.ssc_logits(&b.input).unwrap().unwrap();
    let (seg_b, ssc_b) = loaded.ssc_logits(&b.input).unwrap().unwrap();
    assert_eq!(values(&seg_a.features), values(&seg_b.features));
    assert_eq!(values(&ssc_a), values(&ssc_b));
    let (ea, eb) = (model.encode(&b.input).unwrap(), loaded.encode(&b.input).unwrap());
    assert_eq!(ea.ssc, eb.ssc);
    // A geometry-only model has no SSC.
    let mut geometry = small_config();
    geometry.semantic = SemanticConfig::default();
    geometry.unet.in_channels = 1;
    let g = Lode::new(geometry, &dev).unwrap();
    assert!(!g.is_semantic() && g.ssc_logits(&b.input).unwrap().is_none());
    assert!(g.encode(&b.input).unwrap().ssc.is_none());
}
