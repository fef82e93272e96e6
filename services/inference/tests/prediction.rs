//! Predicted scans (model format version 2): a moving block's predicted scan matches the scan
//! the sonar really takes from the same pose at that horizon; static obstacles stay put.

use shared_types::{BEAM_COUNT, HISTORY_T, MAX_RANGE_M, Pose};
use uuv_inference::policy_input::PolicyInput;
use uuv_inference::prediction::InputLayout;
use uuv_sonar::{Scenario, Sonar, SonarConfig, World};

const EIGHT_KNOTS: f64 = uuv_sonar::scenario::EIGHT_KNOTS_MPS;

fn scenario(center: [f64; 2], size: [f64; 2], velocity: [f64; 2]) -> Scenario {
    let text = format!(
        "name = \"prediction-test\"\n[start]\nx_m = 100.0\ny_m = 400.0\n[target]\nx_m = 1100.0\n\
         y_m = 400.0\n[[obstacles]]\nshape = \"rectangle\"\ncenter = [{:?}, {:?}]\n\
         size = [{:?}, {:?}]\nrotation_deg = 0.0\nvelocity = [{:?}, {:?}]\n",
        center[0], center[1], size[0], size[1], velocity[0], velocity[1]
    );
    Scenario::from_toml_str(&text, "prediction-test").expect("test scenario")
}

/// Runs `scans` scans (t = 0, 1, ...) from `pose(t)` through a [`PolicyInput`] with the given
/// horizons and returns it, the world and the poses.
fn feed(
    s: &Scenario,
    horizons: &[f32],
    scans: usize,
    pose: impl Fn(f64) -> Pose,
) -> (PolicyInput, World, Pose) {
    let mut world = World::new(s);
    let sonar = Sonar::new(SonarConfig::default(), 0);
    let mut input = PolicyInput::new(&InputLayout::predicted(horizons)).expect("layout");
    let mut ranges = [0.0f32; BEAM_COUNT];
    let mut p = pose(0.0);
    for k in 0..scans {
        let t = k as f64;
        world.set_time(t);
        p = pose(t);
        sonar.scan(&world, p, k as u64, &mut ranges);
        input.push_scan(t, p, &ranges);
        input.push_output(0.0, 2.0);
    }
    (input, world, p)
}

/// Column `c` of a `[beam][w]` grid.
fn column(grid: &[f32], w: usize, c: usize) -> [f32; BEAM_COUNT] {
    std::array::from_fn(|b| grid[b * w + c])
}

fn hit_beams(scan: &[f32; BEAM_COUNT]) -> Vec<usize> {
    (0..BEAM_COUNT).filter(|&b| scan[b] < MAX_RANGE_M).collect()
}

#[test]
fn a_block_crossing_at_8_kn_is_predicted_where_the_sonar_sees_it_later() {
    // A 20 x 20 m block 70 m ahead crossing from port to starboard at 8 kn; the vehicle holds
    // still, so the truth at t + h is the scan from the same pose.
    let s = scenario([170.0, 370.0], [20.0, 20.0], [0.0, EIGHT_KNOTS]);
    let horizons = [2.0f32, 4.0];
    let pose = |_t: f64| Pose { x_m: 100.0, y_m: 400.0, psi_rad: 0.0 };
    let scans = 6;
    let (input, mut world, p) = feed(&s, &horizons, scans, pose);
    let w = HISTORY_T + horizons.len();
    let mut grid = vec![0.0; BEAM_COUNT * w];
    let mut side = [0.0; 2 + 2 * HISTORY_T];
    input.features(0.0, 1000.0, &mut grid, &mut side);
    let now = column(&grid, w, HISTORY_T - 1);
    let sonar = Sonar::new(SonarConfig::default(), 0);
    for (k, &h) in horizons.iter().enumerate() {
        let predicted = column(&grid, w, HISTORY_T + k);
        world.set_time((scans - 1) as f64 + f64::from(h));
        let mut truth = [0.0f32; BEAM_COUNT];
        sonar.scan(&world, p, 99, &mut truth);
        let (pb, tb, nb) = (hit_beams(&predicted), hit_beams(&truth), hit_beams(&now));
        let common: Vec<usize> = pb.iter().copied().filter(|b| tb.contains(b)).collect();
        let union = pb.len() + tb.len() - common.len();
        let iou = common.len() as f64 / union as f64;
        let worst = common.iter().map(|&b| (predicted[b] - truth[b]).abs()).fold(0.0f32, f32::max);
        println!(
            "h = {h} s: now beams {:?}, predicted {:?}, truth {:?}, IoU {iou:.2}, worst range \
             error {worst:.2} m",
            (nb.first(), nb.last()),
            (pb.first(), pb.last()),
            (tb.first(), tb.last())
        );
        assert!(iou >= 0.7, "h = {h}: predicted beams overlap the truth by IoU {iou:.2}");
        assert!(worst < 3.0, "h = {h}: range error {worst} m on a common beam");
        // The block has moved on: the port beams it covers now but not at t + h are free in
        // the prediction (it is not drawn at both places).
        let left: Vec<usize> = nb.iter().copied().filter(|b| !tb.contains(b)).collect();
        assert!(!left.is_empty(), "the block moves across beams within {h} s");
        let stale = left.iter().filter(|&&b| predicted[b] < MAX_RANGE_M).count();
        assert!(
            stale <= 1,
            "h = {h}: {stale} of the {} vacated beams still read a return",
            left.len()
        );
    }
}

#[test]
fn static_obstacles_stay_where_the_scan_shows_them() {
    // The vehicle runs north at 2 m/s towards a static block; the predicted scans are taken
    // from the current pose, so they must equal the current scan up to the tracker's noise.
    let s = scenario([200.0, 405.0], [20.0, 30.0], [0.0, 0.0]);
    let horizons = [4.0f32, 8.0, 12.0, 16.0];
    let pose = |t: f64| Pose { x_m: 100.0 + 2.0 * t, y_m: 400.0, psi_rad: 0.0 };
    let (input, _, _) = feed(&s, &horizons, 8, pose);
    let w = HISTORY_T + horizons.len();
    let mut grid = vec![0.0; BEAM_COUNT * w];
    let mut side = [0.0; 2 + 2 * HISTORY_T];
    input.features(0.0, 1000.0, &mut grid, &mut side);
    let now = column(&grid, w, HISTORY_T - 1);
    assert!(!hit_beams(&now).is_empty(), "the block is in view");
    for k in 0..horizons.len() {
        let predicted = column(&grid, w, HISTORY_T + k);
        let worst = (0..BEAM_COUNT).map(|b| (predicted[b] - now[b]).abs()).fold(0.0f32, f32::max);
        println!("h = {} s: largest change from the current scan {worst:.2} m", horizons[k]);
        // 0.3 m/s of false speed (the tracker's static p99) over 16 s is 4.8 m.
        assert!(worst < 5.0, "h = {}: a static block moved {worst} m", horizons[k]);
    }
}

#[test]
fn the_paper_layout_has_no_predicted_columns_and_equals_the_history() {
    let s = scenario([200.0, 405.0], [20.0, 30.0], [0.0, 0.0]);
    let (input, _, _) =
        feed(&s, &[], 3, |t| Pose { x_m: 100.0 + 2.0 * t, y_m: 400.0, psi_rad: 0.0 });
    assert!(input.predictor().is_none());
    assert_eq!(input.grid_len(), BEAM_COUNT * HISTORY_T);
    let (mut a, mut b) = (vec![0.0; BEAM_COUNT * HISTORY_T], vec![0.0; BEAM_COUNT * HISTORY_T]);
    let (mut sa, mut sb) = ([0.0; 22], [0.0; 22]);
    input.features(0.3, 500.0, &mut a, &mut sa);
    input.history().features(0.3, 500.0, &mut b, &mut sb);
    assert_eq!((a, sa), (b, sb));
}
