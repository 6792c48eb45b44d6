//! Derivatives of every baseline network against finite differences (f64), the fast paths
//! against the jets, parameter gradients of every method's loss against finite differences,
//! and a fit of an analytic scene per method.

use super::*;

fn small_config(method: Method) -> BaselineConfig {
    let mut c = BaselineConfig::for_method(method);
    c.siren = SirenConfig {
        width: 12,
        hidden_layers: 3,
        omega: 30.0,
    };
    c.digs.net = c.siren.clone();
    c.ff = FourierConfig {
        features: 6,
        sigma: 2.0,
        width: 10,
        hidden_layers: 2,
    };
    c.bacon = BaconConfig {
        width: 10,
        layers: 3,
        outputs: 2,
        max_frequency: 6.0,
    };
    c
}

fn points(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..3 * n).map(|_| rng.random_range(-0.9..0.9)).collect()
}

fn value_at(net: &BaselineNet, p: [f64; 3]) -> f64 {
    let x = Tensor::from_vec(p.to_vec(), (1, 3), &Device::Cpu).unwrap();
    net.value(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap()[0]
}

/// The finest output's f, grad and Laplacian by jets.
fn finest(net: &BaselineNet, x: &Tensor) -> FieldDerivatives {
    net.jet_fields(x, true).unwrap().pop().unwrap()
}

fn rows(t: &Tensor) -> Vec<Vec<f64>> {
    t.to_dtype(DType::F64).unwrap().to_vec2::<f64>().unwrap()
}

#[test]
fn network_derivatives_match_finite_differences() {
    for method in Method::ALL {
        let net = BaselineNet::new(&small_config(method), 3, DType::F64, &Device::Cpu).unwrap();
        let n = 6;
        let p = points(n, 11);
        let x = Tensor::from_vec(p.clone(), (n, 3), &Device::Cpu).unwrap();
        let field = finest(&net, &x);
        let f = rows(&field.f);
        let g = rows(&field.grad_x);
        let l = rows(field.laplacian.as_ref().unwrap());
        let h = 1e-4;
        for i in 0..n {
            let c = [p[3 * i], p[3 * i + 1], p[3 * i + 2]];
            let f0 = value_at(&net, c);
            assert!(
                (f0 - f[i][0]).abs() < 1e-10,
                "{method}: jet value {} vs {f0}",
                f[i][0]
            );
            let mut lap = 0.0;
            for k in 0..3 {
                let (mut a, mut b) = (c, c);
                a[k] += h;
                b[k] -= h;
                let (fa, fb) = (value_at(&net, a), value_at(&net, b));
                let d = (fa - fb) / (2.0 * h);
                lap += (fa - 2.0 * f0 + fb) / (h * h);
                let tol = 1e-5 * (1.0 + d.abs());
                assert!(
                    (d - g[i][k]).abs() < tol,
                    "{method}: df/dx{k} {} vs fd {d}",
                    g[i][k]
                );
            }
            let tol = 1e-3 * (1.0 + lap.abs());
            assert!(
                (lap - l[i][0]).abs() < tol,
                "{method}: Laplacian {} vs fd {lap}",
                l[i][0]
            );
        }
    }
}

#[test]
fn fast_paths_match_jets() {
    for method in Method::ALL {
        let net = BaselineNet::new(&small_config(method), 5, DType::F64, &Device::Cpu).unwrap();
        let n = 9;
        let x = Tensor::from_vec(points(n, 2), (n, 3), &Device::Cpu).unwrap();
        let fast = net.fields(&x, false).unwrap();
        let jet = net.jet_fields(&x, false).unwrap();
        // BACON: every output scale, not only the finest.
        assert_eq!(fast.len(), jet.len(), "{method}: number of outputs");
        for (fast, jet) in fast.iter().zip(&jet) {
            assert!(
                fast.laplacian.is_none(),
                "{method}: the fast path has no Laplacian"
            );
            for (a, b) in [(&fast.f, &jet.f), (&fast.grad_x, &jet.grad_x)] {
                assert_eq!(a.dims(), b.dims(), "{method}: shapes");
                let d = (a - b)
                    .unwrap()
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_scalar::<f64>()
                    .unwrap();
                assert!(d < 1e-9, "{method}: fast path differs from the jet by {d}");
            }
        }
    }
}

/// The f32 fast path (the fused sine kernels, as `lode fit` runs it) against the f64 jets, at
/// the shipped BACON size: the approximate f32 sine must not move f or grad_x f visibly.
#[test]
fn bacon_f32_fast_path_matches_f64_jets() {
    let config = BaselineConfig::for_method(Method::Bacon);
    let net64 = BaselineNet::new(&config, 9, DType::F64, &Device::Cpu).unwrap();
    let net32 = BaselineNet::new(&config, 9, DType::F32, &Device::Cpu).unwrap();
    let n = 64;
    let x64 = Tensor::from_vec(points(n, 4), (n, 3), &Device::Cpu).unwrap();
    let x32 = x64.to_dtype(DType::F32).unwrap();
    let fast = net32.fields(&x32, false).unwrap();
    let jet = net64.jet_fields(&x64, false).unwrap();
    assert_eq!(fast.len(), config.bacon.outputs);
    for (fast, jet) in fast.iter().zip(&jet) {
        for (a, b) in [(&fast.f, &jet.f), (&fast.grad_x, &jet.grad_x)] {
            let (a, b) = (rows(a), rows(b));
            let scale = b.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
            let d = a
                .iter()
                .flatten()
                .zip(b.iter().flatten())
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                d < 1e-4 * (1.0 + scale),
                "f32 fast path off by {d} (scale {scale})"
            );
        }
    }
}

fn loss_value(net: &BaselineNet, batch: &FitBatch, config: &BaselineConfig, w: f64) -> f64 {
    baseline_loss(net, batch, config, w)
        .unwrap()
        .total
        .to_scalar::<f64>()
        .unwrap()
}

#[test]
fn loss_parameter_gradients_match_finite_differences() {
    for method in Method::ALL {
        let mut config = small_config(method);
        config.fit.on_surface = 7;
        config.fit.off_surface = 9;
        // A milder inter term keeps the finite differences well conditioned.
        config.fit.loss.inter_alpha = 5.0;
        if method == Method::Digs {
            // Keep abs(Laplace f) inside the clamp, where the term is differentiable.
            config.digs.clamp = [0.0, 1e9];
        }
        let net = BaselineNet::new(&config, 7, DType::F64, &Device::Cpu).unwrap();
        let scan = ScanPoints {
            points: (0..20).map(|i| [0.05 * i as f32 - 0.5, 0.3, -0.8]).collect(),
            normals: (0..20).map(|i| [0.1, 0.02 * i as f32, 1.0]).collect(),
            lower: [-1.0, -1.0, -1.0],
            upper: [1.0, 1.0, -0.5],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let batch = FitBatch::draw(&scan, &config.fit, &mut rng, DType::F64, &Device::Cpu).unwrap();
        let w = 100.0;
        let loss = baseline_loss(&net, &batch, &config, w).unwrap();
        if method == Method::Digs {
            assert!(loss.divergence.is_some(), "DiGS's loss has its divergence term");
        }
        let grads = loss.total.backward().unwrap();
        let mut checked = 0;
        for var in net.vars() {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{method}: a parameter without gradient"))
                .flatten_all()
                .unwrap()
                .to_vec1::<f64>()
                .unwrap();
            let orig = var.as_tensor().flatten_all().unwrap().to_vec1::<f64>().unwrap();
            let shape = var.as_tensor().shape().clone();
            for idx in [0, orig.len() / 2, orig.len() - 1] {
                let eps = 1e-6;
                let set = |delta: f64| {
                    let mut v = orig.clone();
                    v[idx] += delta;
                    var.set(&Tensor::from_vec(v, shape.clone(), &Device::Cpu).unwrap())
                        .unwrap();
                };
                set(eps);
                let lp = loss_value(&net, &batch, &config, w);
                set(-eps);
                let lm = loss_value(&net, &batch, &config, w);
                set(0.0);
                let fd = (lp - lm) / (2.0 * eps);
                let tol = 1e-4 * (1.0 + fd.abs().max(g[idx].abs()));
                assert!(
                    (fd - g[idx]).abs() < tol,
                    "{method}: parameter gradient {} vs finite difference {fd}",
                    g[idx]
                );
                checked += 1;
            }
        }
        assert!(checked >= 9, "{method}: checked {checked} entries");
    }
}

/// ONE `backward()` through the fast path's grad_x f gives the same parameter gradients as
/// through the jets' (every method without a Laplacian; BACON over all its output scales).
#[test]
fn fast_path_parameter_gradients_match_jets() {
    for method in Method::ALL {
        let mut config = small_config(method);
        config.fit.on_surface = 7;
        config.fit.off_surface = 9;
        let net = BaselineNet::new(&config, 8, DType::F64, &Device::Cpu).unwrap();
        let scan = ScanPoints {
            points: (0..20).map(|i| [0.05 * i as f32 - 0.5, 0.3, -0.8]).collect(),
            normals: (0..20).map(|i| [0.1, 0.02 * i as f32, 1.0]).collect(),
            lower: [-1.0, -1.0, -1.0],
            upper: [1.0, 1.0, -0.5],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let batch = FitBatch::draw(&scan, &config.fit, &mut rng, DType::F64, &Device::Cpu).unwrap();
        let weights = config.fit.loss.clone();
        let grads = |fields: Vec<FieldDerivatives>| {
            let loss = fields_loss(&fields, &batch, &config, &weights, 0.0).unwrap();
            let g = loss.total.backward().unwrap();
            net.vars()
                .iter()
                .map(|v| {
                    g.get(v.as_tensor())
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f64>()
                        .unwrap()
                })
                .collect::<Vec<_>>()
        };
        let fast = grads(net.fields(&batch.x, false).unwrap());
        let jet = grads(net.jet_fields(&batch.x, false).unwrap());
        for (a, b) in fast.iter().zip(&jet) {
            for (a, b) in a.iter().zip(b) {
                assert!(
                    (a - b).abs() < 1e-9 * (1.0 + b.abs()),
                    "{method}: parameter gradient {a} by the fast path, {b} by the jets"
                );
            }
        }
    }
}

/// Fourier Features through the fused engine (ReLU layers, the features' dense Jacobian)
/// against one `backward()` of the candle graph: the loss parts and every parameter gradient,
/// on a batch of several blocks with a short last tile.
#[test]
fn the_fused_fourier_step_equals_the_graph() {
    let mut config = small_config(Method::Ff);
    config.ff = FourierConfig {
        features: 24,
        sigma: 1.5,
        width: 40,
        hidden_layers: 3,
    };
    config.fit.on_surface = 300;
    config.fit.off_surface = 437;
    let net = BaselineNet::new(&config, 5, DType::F32, &Device::Cpu).unwrap();
    let BaselineNet::Ff(ff) = &net else { unreachable!() };
    assert!(
        ff.mlp()
            .dense_step_applies(&Tensor::zeros((1, 3), DType::F32, &Device::Cpu).unwrap())
    );
    let scan = line_scan();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let batch = FitBatch::draw(&scan, &config.fit, &mut rng, DType::F32, &Device::Cpu).unwrap();
    let fused = fit_gradients(&net, &batch, &config, 0.0).unwrap();
    let graph = baseline_loss(&net, &batch, &config, 0.0).unwrap();
    let (a, b) = (fused.terms, graph.terms);
    for (x, y, name) in [
        (a.sdf, b.sdf, "sdf"),
        (a.inter, b.inter, "inter"),
        (a.normal, b.normal, "normal"),
        (a.eikonal, b.eikonal, "eikonal"),
        (a.total, b.total, "total"),
    ] {
        assert!(
            (x - y).abs() <= 1e-4 * y.abs().max(1e-3),
            "{name}: fused {x}, graph {y}"
        );
    }
    let g = graph.total.backward().unwrap();
    for var in net.vars() {
        let f = rows_flat(fused.grads.get(var.as_tensor()).expect("fused gradient"));
        let r = rows_flat(g.get(var.as_tensor()).expect("graph gradient"));
        let rel = max_rel_diff(&f, &r);
        assert!(rel < 5e-4, "{:?}: relative difference {rel}", var.shape());
    }
}

/// DiGS while its divergence term is on, through the fused forward-mode engine, against one
/// `backward()` of the jets' graph (the loss parts, the divergence and every gradient), and
/// the same for 1 and 3 threads, bit for bit.
#[test]
fn the_fused_divergence_step_equals_the_jets() {
    let mut config = small_config(Method::Digs);
    config.digs.net = SirenConfig {
        width: 32,
        hidden_layers: 3,
        omega: 30.0,
    };
    config.fit.on_surface = 900;
    config.fit.off_surface = 1337;
    let net = BaselineNet::new(&config, 9, DType::F32, &Device::Cpu).unwrap();
    let BaselineNet::Digs(sine) = &net else {
        unreachable!()
    };
    let scan = line_scan();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let batch = FitBatch::draw(&scan, &config.fit, &mut rng, DType::F32, &Device::Cpu).unwrap();
    assert!(sine.mlp().divergence_step_applies(&batch.x));
    let w = 60.0;
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| fit_gradients(&net, &batch, &config, w).unwrap())
    };
    let (fused, three) = (run(1), run(3));
    let graph = baseline_loss(&net, &batch, &config, w).unwrap();
    let (a, b) = (&fused.terms, &graph.terms);
    let (da, db) = (fused.divergence.unwrap(), graph.divergence.unwrap());
    for (x, y, name) in [
        (a.sdf, b.sdf, "sdf"),
        (a.inter, b.inter, "inter"),
        (a.eikonal, b.eikonal, "eikonal"),
        (da, db, "divergence"),
        (a.total, b.total, "total"),
    ] {
        assert!(
            (x - y).abs() <= 2e-4 * y.abs().max(1e-3),
            "{name}: fused {x}, jets {y}"
        );
    }
    assert_eq!(fused.terms.total.to_bits(), three.terms.total.to_bits());
    let g = graph.total.backward().unwrap();
    for var in net.vars() {
        let f = rows_flat(fused.grads.get(var.as_tensor()).expect("fused gradient"));
        let f3 = rows_flat(three.grads.get(var.as_tensor()).expect("fused gradient"));
        assert!(
            f.iter().zip(&f3).all(|(a, b)| a.to_bits() == b.to_bits()),
            "1 and 3 threads differ"
        );
        let r = rows_flat(g.get(var.as_tensor()).expect("graph gradient"));
        let rel = max_rel_diff(&f, &r);
        assert!(rel < 1e-3, "{:?}: relative difference {rel}", var.shape());
    }
}

/// The fused divergence step's gradient along a random direction of all parameters against
/// central differences of DiGS's loss evaluated in f64 through the jets.
#[test]
fn the_fused_divergence_step_matches_finite_differences() {
    let mut config = small_config(Method::Digs);
    config.fit.on_surface = 40;
    config.fit.off_surface = 60;
    // Keep abs(Laplace f) inside the clamp, where the term is differentiable.
    config.digs.clamp = [0.0, 1e9];
    config.fit.loss.inter_alpha = 5.0;
    let net = BaselineNet::new(&config, 7, DType::F32, &Device::Cpu).unwrap();
    let net64 = BaselineNet::new(&config, 7, DType::F64, &Device::Cpu).unwrap();
    // The f64 copy holds exactly the f32 parameters.
    for (a, b) in net.vars().iter().zip(net64.vars()) {
        b.set(&a.as_tensor().to_dtype(DType::F64).unwrap()).unwrap();
    }
    let scan = ScanPoints {
        points: (0..20).map(|i| [0.05 * i as f32 - 0.5, 0.3, -0.8]).collect(),
        normals: (0..20).map(|i| [0.1, 0.02 * i as f32, 1.0]).collect(),
        lower: [-1.0, -1.0, -1.0],
        upper: [1.0, 1.0, -0.5],
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let batch = FitBatch::draw(&scan, &config.fit, &mut rng, DType::F32, &Device::Cpu).unwrap();
    let batch64 = FitBatch {
        x: batch.x.to_dtype(DType::F64).unwrap(),
        normals: batch.normals.to_dtype(DType::F64).unwrap(),
        on_surface: batch.on_surface.to_dtype(DType::F64).unwrap(),
        on: batch.on,
    };
    let w = 100.0;
    let fused = fit_gradients(&net, &batch, &config, w).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let dirs: Vec<Vec<f64>> = net
        .vars()
        .iter()
        .map(|v| (0..v.elem_count()).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect();
    let analytic: f64 = net
        .vars()
        .iter()
        .zip(&dirs)
        .map(|(v, d)| {
            let g = rows_flat(fused.grads.get(v.as_tensor()).unwrap());
            g.iter().zip(d).map(|(a, b)| a * b).sum::<f64>()
        })
        .sum();
    let eps = 1e-6;
    let originals: Vec<Tensor> = net64
        .vars()
        .iter()
        .map(|v| v.as_tensor().copy().unwrap())
        .collect();
    let loss_at = |sign: f64| {
        for ((v, o), d) in net64.vars().iter().zip(&originals).zip(&dirs) {
            let dt = Tensor::from_vec(d.clone(), o.shape(), &Device::Cpu).unwrap();
            v.set(&(o + (dt * (sign * eps)).unwrap()).unwrap()).unwrap();
        }
        loss_value(&net64, &batch64, &config, w)
    };
    let numeric = (loss_at(1.0) - loss_at(-1.0)) / (2.0 * eps);
    let rel = (numeric - analytic).abs() / analytic.abs();
    assert!(
        rel < 1e-3,
        "directional derivative: fused {analytic}, finite differences {numeric}"
    );
}

/// The MLP methods' prediction path (the engine's tiled forward, with the Fourier features on
/// the host) against their graph value, in f32. BACON's prediction is its value (its fused
/// filters are checked against the jets in `bacon_f32_fast_path_matches_f64_jets`).
#[test]
fn predictions_equal_the_graph_values() {
    for method in [Method::Siren, Method::Ff, Method::Digs] {
        let net = BaselineNet::new(&small_config(method), 2, DType::F32, &Device::Cpu).unwrap();
        let n = 1000;
        let p: Vec<f32> = points(n, 12).into_iter().map(|v| v as f32).collect();
        let x = Tensor::from_vec(p, (n, 3), &Device::Cpu).unwrap();
        let fast = rows_flat(&net.predict(&x).unwrap());
        let graph = rows_flat(&net.value(&x).unwrap());
        let scale = graph.iter().fold(0f64, |m, v| m.max(v.abs()));
        let diff = fast
            .iter()
            .zip(&graph)
            .fold(0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            diff <= 1e-5 * scale,
            "{method}: prediction differs from the value by {diff} (scale {scale})"
        );
    }
}

/// 50 points along a line in the lower part of the box, with tilted normals.
fn line_scan() -> ScanPoints {
    ScanPoints {
        points: (0..50)
            .map(|i| [0.03 * i as f32 - 0.7, 0.2 + 0.01 * i as f32, -0.8])
            .collect(),
        normals: (0..50).map(|i| [0.1, 0.02 * i as f32, 1.0]).collect(),
        lower: [-1.0, -1.0, -1.0],
        upper: [1.0, 1.0, -0.5],
    }
}

/// max |a - b| / max |b|.
fn max_rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0f64, |m, v| m.max(v.abs())).max(1e-30);
    a.iter().zip(b).fold(0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}

fn rows_flat(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap()
}

#[test]
fn divergence_weight_anneals_linearly() {
    let d = DigsConfig::default();
    assert_eq!(d.weight_at(0, 100), 100.0);
    assert_eq!(d.weight_at(20, 100), 100.0);
    assert!((d.weight_at(30, 100) - 50.0).abs() < 1e-9);
    assert_eq!(d.weight_at(40, 100), 0.0);
    assert_eq!(d.weight_at(99, 100), 0.0);
}

#[test]
fn config_rejects_unknown_keys_and_parses_methods() {
    let err = BaselineConfig::from_toml("[fit]\niterations = 3\nlearning_rate = 1.0\n").unwrap_err();
    assert!(err.to_string().contains("learning_rate"), "{err}");
    let c = BaselineConfig::from_toml("method = \"digs\"\n[digs]\ndivergence = 10.0\n").unwrap();
    assert_eq!(c.method, Method::Digs);
    assert_eq!(c.digs.divergence, 10.0);
    assert_eq!("bacon".parse::<Method>().unwrap(), Method::Bacon);
    assert!("nerf".parse::<Method>().is_err());
}

/// A ground plane with a box on it, on a 32 x 32 x 8 grid of unit voxels (normalised box
/// [-1, 1]^2 x [-1, -0.5], one voxel = 1/16): surface samples with exact normals and the
/// ground-truth occupancy (voxels that contain surface samples).
fn plane_and_box() -> (ScanPoints, VoxelGrid, Vec<bool>) {
    let grid = VoxelGrid {
        origin: [0.0; 3],
        voxel_size: 1.0,
        dims: [32, 32, 8],
    };
    let (ground, top, b) = (-0.9f32, -0.65f32, 0.3f32);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut points = Vec::new();
    let mut normals = Vec::new();
    while points.len() < 12_000 {
        let (u, v) = (rng.random_range(-1.0f32..1.0), rng.random_range(-1.0f32..1.0));
        let w = rng.random_range(ground..top);
        match rng.random_range(0..6) {
            0 | 1 if u.abs() > b || v.abs() > b => {
                points.push([u, v, ground]);
                normals.push([0.0, 0.0, 1.0]);
            }
            2 => {
                points.push([b * u, b * v, top]);
                normals.push([0.0, 0.0, 1.0]);
            }
            3 => {
                let s = if u > 0.0 { 1.0 } else { -1.0 };
                points.push([s * b, b * v, w]);
                normals.push([s, 0.0, 0.0]);
            }
            4 => {
                let s = if u > 0.0 { 1.0 } else { -1.0 };
                points.push([b * v, s * b, w]);
                normals.push([0.0, s, 0.0]);
            }
            _ => {}
        }
    }
    let mut occ = vec![false; grid.len()];
    for p in &points {
        let v: [usize; 3] =
            std::array::from_fn(|a| (((p[a] + 1.0) * 16.0).floor() as usize).min(grid.dims[a] - 1));
        occ[grid.linear(v)] = true;
    }
    let (lower, upper) = grid_box(&grid);
    (
        ScanPoints {
            points,
            normals,
            lower,
            upper,
        },
        grid,
        occ,
    )
}

fn iou(pred: &[bool], gt: &[bool]) -> f64 {
    let tp = pred.iter().zip(gt).filter(|(p, g)| **p && **g).count();
    let union = pred.iter().zip(gt).filter(|(p, g)| **p || **g).count();
    tp as f64 / union.max(1) as f64
}

/// The settings of the analytic fit: small networks, 300 iterations of 2,048 points, a
/// learning rate of 1e-3 (3e-3 for FF and BACON); FF's features and BACON's band limit are
/// scaled to this 32-voxel scene (sigma 0.5, 4 cycles per unit); DiGS starts from SIREN's
/// initialisation here, as the geometric one needs far more iterations (measured IoU 0.21
/// after 300 and 600 iterations, 0.97 from SIREN's).
fn analytic_config(method: Method) -> BaselineConfig {
    let mut config = BaselineConfig::for_method(method);
    config.siren.width = 64;
    config.digs.net.width = 64;
    config.digs.geometric_init = false;
    config.ff.width = 64;
    config.ff.features = 64;
    config.ff.sigma = 0.5;
    config.bacon.width = 32;
    config.bacon.layers = 3;
    config.bacon.outputs = 2;
    config.bacon.max_frequency = 4.0;
    config.fit.iterations = 300;
    config.fit.on_surface = 1024;
    config.fit.off_surface = 1024;
    config.fit.lr = match method {
        Method::Ff | Method::Bacon => 3e-3,
        _ => 1e-3,
    };
    config
}

/// `LODE_TEST_METHOD=digs` (say) fits one method only, for tuning.
#[test]
fn every_method_fits_a_plane_and_a_box() {
    let (scan, grid, gt) = plane_and_box();
    let only = std::env::var("LODE_TEST_METHOD").ok();
    for method in Method::ALL {
        if only.as_deref().is_some_and(|m| m != method.name()) {
            continue;
        }
        let config = analytic_config(method);
        let t = std::time::Instant::now();
        let net = fit_scan(&scan, &config, 1, &Device::Cpu, |_| {}).unwrap();
        let fit_s = t.elapsed().as_secs_f64();
        let sdf = predict_grid(&net, &grid, 4096, &Device::Cpu).unwrap();
        // Half a voxel (1/32): a voxel is occupied if the surface passes within it.
        let pred: Vec<bool> = sdf.iter().map(|f| f.abs() < 1.0 / 32.0).collect();
        let score = iou(&pred, &gt);
        eprintln!("{method}: IoU {score:.3} after {fit_s:.1} s");
        assert!(score > 0.6, "{method}: IoU {score:.3} on the plane-and-box scene");
    }
}

#[test]
fn digs_initialisation_is_a_bowl_around_the_origin() {
    let config = BaselineConfig::for_method(Method::Digs);
    let net = BaselineNet::new(&config, 0, DType::F64, &Device::Cpu).unwrap();
    let f = |r: f64| value_at(&net, [r, 0.0, 0.0]);
    eprintln!("f(0) {} f(0.5) {} f(1) {}", f(0.0), f(0.5), f(1.0));
    assert!(f(0.0).abs() < 0.05 && f(0.5) > f(0.0) && f(1.0) > f(0.5));
}

#[test]
fn a_fit_is_deterministic_for_a_seed() {
    let (scan, grid, _) = plane_and_box();
    let mut config = small_config(Method::Digs);
    config.fit.iterations = 12;
    config.fit.on_surface = 64;
    config.fit.off_surface = 64;
    let run = |seed| {
        let net = fit_scan(&scan, &config, seed, &Device::Cpu, |_| {}).unwrap();
        predict_grid(&net, &grid, 1000, &Device::Cpu).unwrap()
    };
    let a = run(5);
    assert_eq!(a, run(5), "same seed, same field");
    assert_ne!(a, run(6), "another seed, another field");
}
