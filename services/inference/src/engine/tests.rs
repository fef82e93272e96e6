//! The conv kernels (direct SIMD where this CPU has them, and the portable im2col + faer
//! path) against the naive NCHW oracles of [`crate::reference`]: every channel count with
//! a specialised kernel, some without, odd image sizes; and whole networks with every
//! pooling on odd sizes, the SIMD kernels against the portable path and the f64
//! reference forward.
use super::conv::{DwArgs, FwdArgs, run_dw, run_fwd};
use super::forward::max_pool;
use super::gemm::{self, PORTABLE_NAME};
use super::kernels;
use super::*;
use crate::model::Model;
use crate::reference::{self, RefModel};

fn lcg(seed: &mut u64) -> f32 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32) / (1u64 << 24) as f32 - 0.5
}

fn random(n: usize, seed: &mut u64) -> Vec<f64> {
    (0..n).map(|_| lcg(seed) as f64).collect()
}

/// One NCHW image `[c][h][w]` as a padded x-major image with slack.
fn to_padded(x: &[f64], c: usize, h: usize, w: usize) -> Vec<f32> {
    let mut v = vec![0.0; ((w + 2) * (h + 2) + super::conv::SLACK_PIXELS) * c];
    for ch in 0..c {
        for i in 0..h {
            for j in 0..w {
                v[((j + 1) * (h + 2) + i + 1) * c + ch] = x[(ch * h + i) * w + j] as f32;
            }
        }
    }
    v
}

/// An x-major `[x][y][c]` image as NCHW.
fn from_xmajor(v: &[f32], c: usize, h: usize, w: usize) -> Vec<f64> {
    let mut out = vec![0.0; c * h * w];
    for ch in 0..c {
        for i in 0..h {
            for j in 0..w {
                out[(ch * h + i) * w + j] = v[(j * h + i) * c + ch] as f64;
            }
        }
    }
    out
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn kernel_env_values_parse_against_this_cpu() {
    let best = KernelFamily::best();
    for v in [None, Some(""), Some(" auto "), Some("AUTO")] {
        let s = parse_kernel_env(v).unwrap();
        assert_eq!((s.family, s.source), (best, KernelSource::Detected), "{v:?}");
    }
    for f in KernelFamily::ALL {
        let got = parse_kernel_env(Some(&f.name().to_uppercase()));
        if f.supported() {
            assert_eq!(got, Ok(KernelSelection { family: f, source: KernelSource::Env }));
            assert!(got.unwrap().to_string().contains("forced by UUV_CNN_KERNELS"));
        } else {
            let e = got.unwrap_err();
            assert_eq!(e, KernelEnvError::Unsupported { family: f });
            assert!(e.to_string().contains(f.needs()), "{e}");
        }
    }
    let e = parse_kernel_env(Some("sse2")).unwrap_err();
    assert_eq!(e.to_string(), "UUV_CNN_KERNELS=\"sse2\": expected avx512, avx2, portable or auto");
    assert!(KernelFamily::Portable.supported());
    assert_eq!(KernelFamily::supported_families()[0], KernelFamily::Portable);
}

#[test]
fn a_kernel_choice_is_a_cap_within_what_the_cpu_supports() {
    let best = KernelFamily::best();
    assert_eq!(KernelChoice::Portable.family(), KernelFamily::Portable);
    assert_eq!(KernelChoice::Avx2.family(), KernelFamily::Avx2.min(best));
    assert_eq!(KernelChoice::Avx512.family(), best);
    assert_eq!(KernelChoice::Auto.family(), process_kernels().unwrap().family);
    let (net, _) = odd_network();
    for f in KernelFamily::supported_families() {
        let ws = Workspace::with_kernels(&net, 1, f.into());
        assert_eq!(ws.family(), f);
        // Every layer runs this family's kernel or the portable path, nothing faster.
        for name in ws.kernel_summary().split([' ', '/', ';']) {
            if name.starts_with("avx") {
                assert!(KernelFamily::ALL.iter().any(|g| *g <= f && kernel_of(name, *g)));
            }
        }
    }
}

#[test]
fn the_kernel_env_of_this_test_run_is_valid() {
    // `.ci/run` runs this crate's tests once per family with UUV_CNN_KERNELS set: a value
    // this CPU cannot run must fail the run, not fall back silently.
    let s = process_kernels().unwrap_or_else(|e| panic!("{e}"));
    println!("this run's kernels: {s}");
    assert_eq!(Workspace::new(&odd_network().0, 1).family(), s.family);
}

/// Whether the kernel named `name` is one of `family`'s own.
fn kernel_of(name: &str, family: KernelFamily) -> bool {
    match family {
        KernelFamily::Portable => name == PORTABLE_NAME,
        f => name.starts_with(f.name()),
    }
}

#[test]
fn conv_kernels_match_the_naive_oracle() {
    let mut combos: Vec<(usize, usize)> =
        [1, 8, 16, 32, 64].iter().flat_map(|&ci| [8, 16, 32, 64].map(|co| (ci, co))).collect();
    // Channel counts without a specialised kernel on one side or both.
    combos.extend([(3, 5), (2, 8), (8, 12), (24, 16), (16, 3)]);
    let sizes = [(1, 1), (3, 1), (2, 4), (7, 3), (13, 5), (20, 5), (25, 2), (40, 10)];
    let mut seed = 1;
    // The families this CPU can run; a kernel it cannot run is skipped, never counted.
    let families = KernelFamily::supported_families();
    for f in KernelFamily::ALL.iter().filter(|f| !f.supported()) {
        println!("skipped the {f} kernels: this CPU lacks {}", f.needs());
    }
    // Per family: kernel runs checked whose name is the family's (direct kernels).
    let mut runs = vec![0usize; families.len()];
    for &(ci, co) in &combos {
        for &(h, w) in &sizes {
            let x = random(ci * h * w, &mut seed);
            let wt = random(co * ci * 9, &mut seed); // PyTorch [o][c][kh][kw]
            let b = random(co, &mut seed);
            let dy = random(co * h * w, &mut seed);
            let mut want_y = reference::conv2d_direct(&x, ci, h, w, &wt, &b, co);
            for v in &mut want_y {
                *v = v.max(0.0);
            }
            let want_dx = reference::conv2d_input_grad(&dy, co, h, w, &wt, ci);
            let want_dw = reference::conv2d_weight_grad(&x, ci, h, w, &dy, co);
            let (xp, dyp) = (to_padded(&x, ci, h, w), to_padded(&dy, co, h, w));
            // The engine's parameter layout [o][kh][kw][c].
            let mut wp_params = vec![0.0f32; 9 * ci * co];
            for o in 0..co {
                for c in 0..ci {
                    for kh in 0..3 {
                        for kw in 0..3 {
                            wp_params[((o * 3 + kh) * 3 + kw) * ci + c] =
                                wt[((o * ci + c) * 3 + kh) * 3 + kw] as f32;
                        }
                    }
                }
            }
            let b32: Vec<f32> = b.iter().map(|&v| v as f32).collect();
            // Enough for the portable path in both directions (unused by the others).
            let mut scratch = vec![0.0f32; gemm::scratch_len(h, w, ci.max(co), ci.max(co))];
            for (fi, family) in families.iter().enumerate() {
                let isa = family.isa();
                let fwd = kernels::select_fwd(ci, co, isa);
                let (dx, dw) = (kernels::select_fwd(co, ci, isa), kernels::select_dw(ci, co, isa));
                runs[fi] +=
                    [fwd.name, dx.name, dw.name].iter().filter(|n| kernel_of(n, *family)).count();
                let what = format!("{ci}->{co} on {h}x{w}, {}/{}/{}", fwd.name, dx.name, dw.name);
                // Forward with bias and ReLU; NaN marks outputs never written.
                let mut wp = vec![0.0; fwd.layout.len(ci, co)];
                fwd.layout.pack_forward(&wp_params, ci, co, &mut wp);
                let mut out = vec![f32::NAN; h * w * co];
                run_fwd(
                    fwd,
                    FwdArgs {
                        input: &xp,
                        weights: &wp,
                        bias: Some(&b32),
                        h,
                        w,
                        ci,
                        co,
                        out: &mut out,
                        offset: 0,
                        col_stride: h * co,
                        pool2x1: None,
                        pool2x2: None,
                        scratch: &mut scratch,
                    },
                );
                let d = max_abs_diff(&from_xmajor(&out, co, h, w), &want_y);
                assert!(d < 1e-4, "forward {what}: max abs diff {d}");
                // The same into the interior of a padded image: the border stays intact.
                let mut img = vec![7.0f32; (w + 2) * (h + 2) * co];
                run_fwd(
                    fwd,
                    FwdArgs {
                        input: &xp,
                        weights: &wp,
                        bias: Some(&b32),
                        h,
                        w,
                        ci,
                        co,
                        out: &mut img,
                        offset: (h + 3) * co,
                        col_stride: (h + 2) * co,
                        pool2x1: None,
                        pool2x2: None,
                        scratch: &mut scratch,
                    },
                );
                for j in 0..w + 2 {
                    for i in 0..h + 2 {
                        let px = &img[(j * (h + 2) + i) * co..][..co];
                        if j == 0 || i == 0 || j == w + 1 || i == h + 1 {
                            assert!(px.iter().all(|&v| v == 7.0), "border {what}");
                        } else {
                            assert_eq!(px, &out[((j - 1) * h + i - 1) * co..][..co], "{what}");
                        }
                    }
                }
                // Fused 2 x 1 pooling = the separate pass over `out`, values and codes.
                if fwd.pools_2x1 && h >= 2 {
                    let l = ConvShape {
                        cin: ci,
                        cout: co,
                        h,
                        w,
                        ho: h / 2,
                        wo: w,
                        pool: Pool::P2x1,
                        w_off: 0,
                        b_off: 0,
                    };
                    let mut want = vec![7.0f32; l.out_image() * co];
                    let mut want_codes = vec![9u8; l.out_pixels() * co];
                    max_pool(KernelFamily::Portable, &out, &l, &mut want, &mut want_codes);
                    let mut got = vec![7.0f32; l.out_image() * co];
                    let mut codes = vec![9u8; l.out_pixels() * co];
                    run_fwd(
                        fwd,
                        FwdArgs {
                            input: &xp,
                            weights: &wp,
                            bias: Some(&b32),
                            h,
                            w,
                            ci,
                            co,
                            out: &mut got,
                            offset: (l.ho + 3) * co,
                            col_stride: (l.ho + 2) * co,
                            pool2x1: Some(&mut codes),
                            pool2x2: None,
                            scratch: &mut scratch,
                        },
                    );
                    assert_eq!(got, want, "fused pooling {what}");
                    assert_eq!(codes, want_codes, "fused pooling codes {what}");
                }
                // Input gradient: the flipped kernel on the padded output gradient.
                let mut wd = vec![0.0; dx.layout.len(co, ci)];
                dx.layout.pack_input_grad(&wp_params, ci, co, &mut wd);
                let mut gx = vec![f32::NAN; h * w * ci];
                run_fwd(
                    dx,
                    FwdArgs {
                        input: &dyp,
                        weights: &wd,
                        bias: None,
                        h,
                        w,
                        ci: co,
                        co: ci,
                        out: &mut gx,
                        offset: 0,
                        col_stride: h * ci,
                        pool2x1: None,
                        pool2x2: None,
                        scratch: &mut scratch,
                    },
                );
                let d = max_abs_diff(&from_xmajor(&gx, ci, h, w), &want_dx);
                assert!(d < 1e-4, "input gradient {what}: max abs diff {d}");
                // Weight gradient, accumulated onto 1.0.
                let mut g = vec![1.0f32; 9 * ci * co];
                let scratch = &mut scratch;
                run_dw(dw, DwArgs { input: &xp, dz: &dyp, h, w, ci, co, dw: &mut g, scratch });
                let mut got = vec![0.0; 9 * ci * co];
                for o in 0..co {
                    for c in 0..ci {
                        for kh in 0..3 {
                            for kw in 0..3 {
                                got[((o * ci + c) * 3 + kh) * 3 + kw] =
                                    g[((kw * 3 + kh) * ci + c) * co + o] as f64 - 1.0;
                            }
                        }
                    }
                }
                let d = max_abs_diff(&got, &want_dw);
                assert!(d < 1e-4, "weight gradient {what}: max abs diff {d}");
            }
        }
    }
    for (family, n) in families.iter().zip(&runs) {
        println!("{family}: {n} kernel runs of its own checked");
        // A family this CPU supports runs its own kernels wherever they exist.
        if *family != KernelFamily::Portable {
            let k = kernels::select_fwd(16, 16, family.isa());
            assert!(kernel_of(k.name, *family), "{family} selects {} for 16->16", k.name);
            assert!(*n > 0, "no {family} kernel was checked");
        }
    }
}

/// A network with every pooling, floors on odd sizes and specialised channel counts.
fn odd_network() -> (Network, Vec<f32>) {
    let config = NetworkConfig {
        input_height: 13,
        input_width: 7,
        side_inputs: 3,
        conv: vec![
            ConvSpec { out_channels: 8, pool: Pool::P2x1 }, // 13x7 -> 6x7
            ConvSpec { out_channels: 16, pool: Pool::P2x2 }, // -> 3x3
            ConvSpec { out_channels: 32, pool: Pool::None }, // 3x3
            ConvSpec { out_channels: 64, pool: Pool::P2x1 }, // -> 1x3
            ConvSpec { out_channels: 8, pool: Pool::None }, // 1x3
            ConvSpec { out_channels: 16, pool: Pool::None }, // 1x3
        ],
        dense_hidden: vec![6],
        outputs: 2,
        dropout_keep: 0.6,
        output_activation: OutputActivation::Tanh,
    };
    let net = Network::new(config).unwrap();
    let mut p = net.init_params(3);
    let mut seed = 5;
    for t in net.tensors() {
        if t.name.ends_with(".bias") {
            for v in &mut p[t.offset..t.offset + t.len()] {
                *v = 0.2 * lcg(&mut seed);
            }
        }
    }
    (net, p)
}

#[test]
fn simd_and_portable_networks_match_the_reference_forward_and_each_other() {
    let (net, params) = odd_network();
    let norm = Normalization::standard(net.config(), Default::default());
    let scaling = InputScaling::new(&norm);
    let n = 5;
    let mut seed = 9;
    let grid: Vec<f32> = (0..n * net.grid_len()).map(|_| 120.0 * (lcg(&mut seed) + 0.5)).collect();
    let side: Vec<f32> = (0..n * net.side_len()).map(|_| 2.0 * lcg(&mut seed)).collect();
    let d_out: Vec<f32> = (0..n * 2).map(|_| lcg(&mut seed)).collect();
    let mut portable = Workspace::with_options(&net, n, KernelChoice::Portable, ConvAlgo::Direct);
    let summary = portable.kernel_summary();
    assert!(!summary.contains("avx"), "{summary}");
    assert_eq!(summary.matches(PORTABLE_NAME).count(), 3 * 6 - 1, "{summary}");
    let ctx = Some(DropoutCtx { seed: 1, step: 2, first_sample: 0 });
    let yp = forward(&net, &params, &scaling, &grid, &side, n, &mut portable, ctx).to_vec();
    let mut gp = vec![0.0f32; net.param_count()];
    backward(&net, &params, &d_out, n, &mut portable, true, &mut gp);
    let choices = [KernelChoice::Portable, KernelChoice::Avx2, KernelChoice::Avx512];
    let runs = choices.into_iter().flat_map(|k| ConvAlgo::ALL.map(|a| (k, a)));
    for (isa, algo) in runs.chain([(KernelChoice::Auto, process_conv().unwrap())]) {
        let mut ws = Workspace::with_options(&net, n, isa, algo);
        println!("{isa:?} {algo}: {}", ws.kernel_summary());
        let wino = ws.kernel_summary().matches("wino").count();
        match algo {
            ConvAlgo::Direct => assert_eq!(wino, 0),
            ConvAlgo::Winograd => assert_eq!(wino, net.conv_layers().len()),
            ConvAlgo::Auto => assert_eq!(wino, 0, "auto: the measured rule is direct"),
        }
        let y = forward(&net, &params, &scaling, &grid, &side, n, &mut ws, ctx).to_vec();
        let mut g = vec![0.0f32; net.param_count()];
        backward(&net, &params, &d_out, n, &mut ws, true, &mut g);
        let dy = y.iter().zip(&yp).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(dy < 1e-5, "{isa:?} {algo}: outputs differ by {dy}");
        for t in net.tensors() {
            let (a, p) = (&g[t.offset..t.offset + t.len()], &gp[t.offset..t.offset + t.len()]);
            let scale = p.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let d = a.iter().zip(p).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(scale > 0.0, "{}: no gradient reaches this tensor", t.name);
            let name = &t.name;
            assert!(d <= 1e-4 * scale, "{isa:?} {algo} {name}: gradients differ by {d} ({scale})");
        }
    }
    let mut auto = Workspace::new(&net, n);
    // Without dropout against the f64 reference forward, and batch 1 against batch n.
    let model = Model::new(net.clone(), params.clone(), norm, "test").unwrap();
    let r = RefModel::from_bytes(&model.to_bytes(&[], &[])).unwrap();
    let yb = forward(&net, &params, &scaling, &grid, &side, n, &mut auto, None).to_vec();
    let mut one = Workspace::new(&net, 1);
    for s in 0..n {
        let g = &grid[s * net.grid_len()..(s + 1) * net.grid_len()];
        let sd = &side[s * net.side_len()..(s + 1) * net.side_len()];
        let y1 = forward(&net, &params, &scaling, g, sd, 1, &mut one, None);
        let want = r.forward(g, sd);
        for i in 0..2 {
            assert!((y1[i] - yb[s * 2 + i]).abs() < 1e-6, "batch 1 vs batch {n}");
            let phys = model.normalization().denormalize_output(i, y1[i]) as f64;
            let (lo, hi) = model.output_range(i);
            let d = (phys - want[i]).abs() / (hi - lo) as f64;
            assert!(d < 1e-5, "sample {s} output {i}: relative diff {d}");
        }
    }
}

#[test]
fn new_parameters_on_the_same_workspace_are_packed_again() {
    let (net, p1) = odd_network();
    let mut p2 = p1.clone();
    let l = net.conv_layers()[2];
    p2[l.w_off + 5] += 0.25; // one conv weight
    p2[l.b_off] -= 0.1; // one conv bias
    let scaling = InputScaling::identity(net.side_len());
    let n = 2;
    let mut seed = 3;
    let grid: Vec<f32> = (0..n * net.grid_len()).map(|_| lcg(&mut seed) + 0.5).collect();
    let side: Vec<f32> = (0..n * net.side_len()).map(|_| lcg(&mut seed)).collect();
    let d_out = [0.3f32, -0.2, 0.1, 0.4];
    let run = |ws: &mut Workspace, p: &[f32]| {
        let y = forward(&net, p, &scaling, &grid, &side, n, ws, None).to_vec();
        let mut g = vec![0.0f32; net.param_count()];
        backward(&net, p, &d_out, n, ws, false, &mut g);
        (y, g)
    };
    let mut reused = Workspace::new(&net, n);
    let first = run(&mut reused, &p1);
    let changed = run(&mut reused, &p2);
    let fresh = run(&mut Workspace::new(&net, n), &p2);
    assert_ne!(first.0, changed.0, "the changed weights must change the output");
    assert_eq!(changed, fresh, "a reused workspace must give a fresh one's bits");
    assert_eq!(run(&mut reused, &p1), first, "and back");
}

#[test]
fn winograd_kernels_match_the_naive_oracle() {
    use super::conv::Tile;
    let combos = [(1, 8), (8, 16), (16, 32), (32, 32), (32, 64), (64, 8), (3, 5), (8, 12), (16, 3)];
    let sizes = [(1, 1), (3, 1), (2, 4), (7, 3), (13, 5), (5, 7), (20, 5), (40, 10)];
    let mut seed = 11;
    let families = KernelFamily::supported_families();
    let mut checked = vec![0usize; families.len()];
    for &(ci, co) in &combos {
        for &(h, w) in &sizes {
            let x = random(ci * h * w, &mut seed);
            let wt = random(co * ci * 9, &mut seed);
            let b = random(co, &mut seed);
            let dy = random(co * h * w, &mut seed);
            let mut want_y = reference::conv2d_direct(&x, ci, h, w, &wt, &b, co);
            for v in &mut want_y {
                *v = v.max(0.0);
            }
            let want_dx = reference::conv2d_input_grad(&dy, co, h, w, &wt, ci);
            let (xp, dyp) = (to_padded(&x, ci, h, w), to_padded(&dy, co, h, w));
            let mut wp_params = vec![0.0f32; 9 * ci * co];
            for o in 0..co {
                for c in 0..ci {
                    for k in 0..9 {
                        wp_params[(o * 9 + k) * ci + c] = wt[(o * ci + c) * 9 + k] as f32;
                    }
                }
            }
            let b32: Vec<f32> = b.iter().map(|&v| v as f32).collect();
            for (fi, family) in families.iter().enumerate() {
                for tile in [Tile::F2X2, Tile::F4X2, Tile::F4X4] {
                    let k = winograd::select(tile, family.isa());
                    let what = format!("{ci}->{co} on {h}x{w}, {}", k.name);
                    assert!(kernel_of(k.name, *family) || k.name.starts_with("wino"), "{what}");
                    let mut scratch = vec![0.0f32; k.scratch(h, w, ci.max(co), ci.max(co))];
                    let mut wp = vec![0.0; k.layout.len(ci, co)];
                    k.layout.pack_forward(&wp_params, ci, co, &mut wp);
                    macro_rules! args {
                        ($out:expr, $offset:expr, $col_stride:expr, $p1:expr, $p2:expr) => {
                            FwdArgs {
                                input: &xp,
                                weights: &wp,
                                bias: Some(&b32),
                                h,
                                w,
                                ci,
                                co,
                                out: $out,
                                offset: $offset,
                                col_stride: $col_stride,
                                pool2x1: $p1,
                                pool2x2: $p2,
                                scratch: &mut scratch,
                            }
                        };
                    }
                    let mut out = vec![f32::NAN; h * w * co];
                    run_fwd(k, args!(&mut out, 0, h * co, None, None));
                    let d = max_abs_diff(&from_xmajor(&out, co, h, w), &want_y);
                    assert!(d < 1e-4, "forward {what}: max abs diff {d}");
                    // Fused pooling = the engine's pooling of the unpooled output, bit for bit.
                    for pool in [Pool::P2x1, Pool::P2x2] {
                        let (ph, pw) = pool.window();
                        if h < ph || w < pw {
                            continue;
                        }
                        let l = ConvShape {
                            cin: ci,
                            cout: co,
                            h,
                            w,
                            ho: h / ph,
                            wo: w / pw,
                            pool,
                            w_off: 0,
                            b_off: 0,
                        };
                        let mut want = vec![7.0f32; l.out_image() * co];
                        let mut want_codes = vec![9u8; l.out_pixels() * co];
                        max_pool(KernelFamily::Portable, &out, &l, &mut want, &mut want_codes);
                        let mut got = vec![7.0f32; l.out_image() * co];
                        let mut codes = vec![9u8; l.out_pixels() * co];
                        let (p1, p2) = if pool == Pool::P2x1 {
                            (Some(&mut codes[..]), None)
                        } else {
                            (None, Some(&mut codes[..]))
                        };
                        run_fwd(k, args!(&mut got, (l.ho + 3) * co, (l.ho + 2) * co, p1, p2));
                        assert_eq!(got, want, "fused {pool:?} pooling {what}");
                        assert_eq!(codes, want_codes, "fused {pool:?} pooling codes {what}");
                    }
                    // Input gradient: flipped weights, no bias, `co -> ci`.
                    let mut wd = vec![0.0; k.layout.len(co, ci)];
                    k.layout.pack_input_grad(&wp_params, ci, co, &mut wd);
                    let mut gx = vec![f32::NAN; h * w * ci];
                    run_fwd(
                        k,
                        FwdArgs {
                            input: &dyp,
                            weights: &wd,
                            bias: None,
                            h,
                            w,
                            ci: co,
                            co: ci,
                            out: &mut gx,
                            offset: 0,
                            col_stride: h * ci,
                            pool2x1: None,
                            pool2x2: None,
                            scratch: &mut scratch,
                        },
                    );
                    let d = max_abs_diff(&from_xmajor(&gx, ci, h, w), &want_dx);
                    assert!(d < 1e-4, "input gradient {what}: max abs diff {d}");
                    checked[fi] += 1;
                }
            }
        }
    }
    for (family, n) in families.iter().zip(&checked) {
        println!("{family}: {n} Winograd kernel runs checked");
        assert!(*n > 0);
    }
}

#[test]
fn dense_env_values_parse() {
    use super::select::{DenseStorage, parse_dense_env, process_dense};
    for v in [None, Some(""), Some(" f32 "), Some("F32")] {
        assert_eq!(parse_dense_env(v), Ok(DenseStorage::F32), "{v:?}");
    }
    assert_eq!(parse_dense_env(Some("F16")), Ok(DenseStorage::F16));
    let e = parse_dense_env(Some("bf16")).unwrap_err();
    assert_eq!(e.to_string(), "UUV_CNN_DENSE=\"bf16\": expected f32 or f16");
    // This test run's value (CI may set it) must be valid.
    assert!(process_dense().is_ok());
}

#[test]
fn conv_env_values_parse() {
    for v in [None, Some(""), Some(" auto "), Some("AUTO")] {
        assert_eq!(parse_conv_env(v), Ok(ConvAlgo::Auto), "{v:?}");
    }
    assert_eq!(parse_conv_env(Some("Direct")), Ok(ConvAlgo::Direct));
    assert_eq!(parse_conv_env(Some("winograd")), Ok(ConvAlgo::Winograd));
    let e = parse_conv_env(Some("fft")).unwrap_err();
    assert_eq!(e.to_string(), "UUV_CNN_CONV=\"fft\": expected direct, winograd or auto");
    // This test run's value (CI may set it) must be valid.
    let algo = process_conv().unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(Workspace::new(&odd_network().0, 1).conv_algo(), algo);
}
