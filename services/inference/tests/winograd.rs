//! Winograd against the reference forward on the shipped architectures: the committed models
//! (the default 8/16/16/32 network, on the paper's 80 x 10 input and on the motion-aware
//! 80 x 14 one) and the paper-sized 16/32/32/64 network (seeded weights, as the benchmark),
//! every kernel family this CPU has, the direct path forced, Winograd forced and the rule.

use std::path::Path;

use uuv_inference::engine::{ConvAlgo, KernelFamily, NetworkConfig, Workspace};
use uuv_inference::model::Model;
use uuv_inference::reference::RefModel;

fn lcg(seed: &mut u64) -> f32 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32) / (1u64 << 24) as f32
}

/// Sonar-like grids: open water (120 m) with a few obstacles at random ranges.
fn grids(n: usize, len: usize, seed: &mut u64) -> Vec<f32> {
    (0..n * len)
        .map(|_| {
            let r = lcg(seed);
            if r < 0.7 { 120.0 } else { 120.0 * lcg(seed) }
        })
        .collect()
}

#[test]
fn winograd_matches_the_reference_forward_on_the_shipped_architectures() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut models: Vec<(String, Model)> = ["default", "motion"]
        .iter()
        .map(|m| {
            let path = root.join(format!("models/{m}.safetensors"));
            (m.to_string(), Model::load(&path).unwrap_or_else(|e| panic!("{e}")))
        })
        .collect();
    models.push(("paper-sized".into(), Model::random(NetworkConfig::paper_sized(), 1).unwrap()));
    let mut seed = 17;
    for (name, model) in &models {
        let reference = RefModel::from_bytes(&model.to_bytes(&[], &[])).unwrap();
        let (gl, sl) = (model.network().grid_len(), model.network().side_len());
        let n = 24;
        let grid = grids(n, gl, &mut seed);
        let side: Vec<f32> = (0..n * sl).map(|i| if i % sl == 1 { 800.0 } else { 0.3 }).collect();
        let want: Vec<f64> = (0..n)
            .flat_map(|s| reference.forward(&grid[s * gl..][..gl], &side[s * sl..][..sl]))
            .collect();
        for family in KernelFamily::supported_families() {
            for algo in ConvAlgo::ALL {
                let mut ws = Workspace::with_options(model.network(), 1, family.into(), algo);
                let mut worst = 0.0f64;
                for s in 0..n {
                    let mut out = [0.0f32; 2];
                    model.forward(&mut ws, &grid[s * gl..][..gl], &side[s * sl..][..sl], &mut out);
                    for i in 0..2 {
                        // In the network's normalised output space ([-1, 1]).
                        let (lo, hi) = model.output_range(i);
                        let d = (out[i] as f64 - want[s * 2 + i]).abs() * 2.0 / (hi - lo) as f64;
                        worst = worst.max(d);
                    }
                }
                println!(
                    "{name} {family} {algo}: max abs diff {worst:.2e} ({})",
                    ws.kernel_summary()
                );
                assert!(worst <= 1e-4, "{name} {family} {algo}: max abs diff {worst}");
            }
        }
    }
}
