//! The per-cycle path allocates nothing: batch-1 forward, `CnnPolicy::decide`,
//! `DqnPolicy::decide` and the classical planners' `decide`, counted with a counting global
//! allocator (this test binary only, one test so no other thread allocates meanwhile).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use shared_types::Pose;
use uuv_inference::engine::{KernelChoice, NetworkConfig, Workspace};
use uuv_inference::model::Model;
use uuv_inference::policy::{CnnPolicy, DqnPolicy, Observation, Policy, classical_by_name, dqn};
use uuv_inference::prediction::InputLayout;

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);

// SAFETY: delegates every call unchanged to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn batch1_forward_cnn_and_classical_decide_allocate_nothing() {
    // The paper's input (two sizes), and the motion-aware input (predicted scans: the tracker
    // and the ray casts run in every decision).
    let motion = InputLayout::predicted(&[4.0, 8.0, 12.0, 16.0]);
    let wide = NetworkConfig { input_width: motion.grid_width(), ..NetworkConfig::default() };
    for (config, layout) in [
        (NetworkConfig::default(), InputLayout::standard()),
        (NetworkConfig::paper_sized(), InputLayout::standard()),
        (wide, motion),
    ] {
        let model = Model::random(config, 5).unwrap().with_inputs(layout.clone()).unwrap();
        let grid = vec![37.0f32; layout.grid_len()];
        let side = vec![0.1f32; 22];
        // The fastest kernels of this CPU, and the portable path (im2col + faer).
        for kernels in [KernelChoice::Auto, KernelChoice::Portable] {
            let mut ws = Workspace::with_kernels(model.network(), 1, kernels);
            let mut out = [0.0f32; 2];
            let before = ALLOCS.load(Ordering::SeqCst);
            for _ in 0..50 {
                model.forward(&mut ws, &grid, &side, &mut out);
            }
            let n = ALLOCS.load(Ordering::SeqCst) - before;
            assert_eq!(n, 0, "batch-1 forward ({kernels:?}) allocated {n} times");
            assert!(out[0].is_finite());
        }

        let mut policy = CnnPolicy::new(model).unwrap();
        let mut ranges = [120.0f32; 80];
        let before = ALLOCS.load(Ordering::SeqCst);
        for k in 0..30u64 {
            ranges[(k % 80) as usize] = 20.0 + k as f32;
            // A block drifting across the bow: clusters, tracks with velocities, predictions.
            for b in 0..8 {
                ranges[(30 + k as usize + b) % 80] = 60.0 - k as f32;
            }
            ranges[3] = if k % 7 == 0 { f32::NAN } else { 50.0 };
            let c = policy.decide(&observation(k, &ranges, 400.0 + k as f64, 0.1));
            assert!(c.yaw_delta_rad.is_finite());
        }
        let n = ALLOCS.load(Ordering::SeqCst) - before;
        assert_eq!(n, 0, "CnnPolicy::decide allocated {n} times");
        assert_eq!(policy.rejected_inputs(), 5); // k = 0, 7, 14, 21, 28
    }
    classical_decide_allocates_nothing();
    dqn_decide_allocates_nothing();
}

/// Every classical planner, on walls, NaNs and a stalled pose (the potential field's escape
/// fires).
fn classical_decide_allocates_nothing() {
    let vehicle = uuv_dynamics::VehicleParams::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(uuv_dynamics::DEFAULT_VEHICLE_PATH),
    )
    .unwrap();
    for name in ["straight", "gap", "vfh", "apf"] {
        let mut policy = classical_by_name(name, &vehicle, 4.1, None).unwrap();
        let mut ranges = [120.0f32; 80];
        let before = ALLOCS.load(Ordering::SeqCst);
        // Walls, NaNs and a stalled pose (the potential field's escape fires) included.
        for k in 0..80u64 {
            ranges[(k % 80) as usize] = 10.0 + (k % 13) as f32;
            ranges[40] = if k % 7 == 0 { f32::NAN } else { 15.0 };
            let obs = Observation {
                cycle: k,
                time_s: k as f64,
                pose: Pose { x_m: 10.0, y_m: 400.0, psi_rad: 0.01 * k as f64 },
                speed_mps: 4.0,
                ranges_m: &ranges,
                target_x_m: 1100.0,
                target_y_m: 400.0,
            };
            let c = policy.decide(&obs);
            assert!(c.yaw_delta_rad.is_finite());
        }
        let n = ALLOCS.load(Ordering::SeqCst) - before;
        assert_eq!(n, 0, "{name}: decide allocated {n} times");
    }
}

/// The DQN baseline's greedy decision (forward + argmax + feedback), on NaNs too.
fn dqn_decide_allocates_nothing() {
    let model = dqn::random_q_model(dqn::q_network_config(), 3).unwrap();
    let mut policy = DqnPolicy::new(model, 4.1).unwrap();
    let mut ranges = [120.0f32; 80];
    let before = ALLOCS.load(Ordering::SeqCst);
    for k in 0..30u64 {
        ranges[(k % 80) as usize] = 20.0 + k as f32;
        ranges[5] = if k % 10 == 0 { f32::NAN } else { 40.0 };
        let c = policy.decide(&observation(k, &ranges, 400.0 + k as f64, -0.2));
        assert!(c.yaw_delta_rad.abs() <= std::f64::consts::FRAC_PI_4 + 1e-12);
        assert_eq!(c.speed_mps, 4.1);
    }
    let n = ALLOCS.load(Ordering::SeqCst) - before;
    assert_eq!(n, 0, "DqnPolicy::decide allocated {n} times");
    assert_eq!(policy.rejected_inputs(), 3); // k = 0, 10, 20
}

/// Decision `k` at 4 m/s from (10, `y_m`) heading `psi_rad`, target at (1100, 400).
fn observation(k: u64, ranges: &[f32; 80], y_m: f64, psi_rad: f64) -> Observation<'_> {
    Observation {
        cycle: k,
        time_s: k as f64,
        pose: Pose { x_m: 10.0, y_m, psi_rad },
        speed_mps: 4.0,
        ranges_m: ranges,
        target_x_m: 1100.0,
        target_y_m: 400.0,
    }
}
