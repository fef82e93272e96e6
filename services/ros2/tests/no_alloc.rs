//! The bridge's per-cycle work allocates nothing (a counting global allocator, every thread
//! counted): what its reader threads do with each decoded message (validate an Odometry or a
//! LaserScan, put the result into the store) and what the cycle does (copy the latest value
//! out, the state of a fix with the anchor and the heading unwrap, the twist of a guidance,
//! the ENU state of a vehicle state). RustDDS's own receive and deserialisation (which
//! allocate the message's strings and sequences) run on the reader thread before this and are
//! not part of it; the publisher (`--mode publish`) is off the cycle's path.

use shared_types::alloc_count::{CountingAllocator, allocations};
use shared_types::{BEAM_COUNT, Guidance, VehicleState};
use uuv_mavlink::frames::{Anchor, NedFix, Unwrap};
use uuv_ros2::dds::Store;
use uuv_ros2::frames::{self, EnuState, PlanarFix};
use uuv_ros2::msg::{LaserScan, Odometry};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn the_cycle_and_the_readers_work_allocate_nothing() {
    let mut odom = Odometry::default();
    odom.header.frame_id = "odom".into();
    odom.child_frame_id = "base_link".into();
    let mut scan = LaserScan::default();
    frames::scan_geometry(&mut scan);
    let mut ranges = [60.0f32; BEAM_COUNT];
    ranges[5] = 120.0;
    frames::scan_ranges_into(&ranges, &mut scan.ranges);
    let mut bad_scan = scan.clone();
    bad_scan.ranges[3] = f32::NAN;
    let fixes = Store::<PlanarFix>::default();
    let scans = Store::<[f32; BEAM_COUNT]>::default();
    // warm up: the first put and the thread-local state of the logger
    fixes.put(frames::fix_of_odometry(&odom), 0.0, "/o");
    scans.put(frames::ranges_of_scan(&bad_scan), 0.0, "/s");
    scans.put(frames::ranges_of_scan(&scan), 0.0, "/s");
    let anchor = Anchor::at(100.0, 400.0, &NedFix::default());
    let mut unwrap = Unwrap::default();
    let mut out = Vec::with_capacity(BEAM_COUNT);
    let mut sink = 0.0;

    let before = allocations();
    for i in 0..2000u32 {
        let f = f64::from(i);
        // a reader thread: one Odometry, one LaserScan (every 10th malformed)
        odom.pose.pose.position.x = f;
        odom.pose.pose.orientation = frames::quaternion_of_yaw(0.001 * f);
        fixes.put(frames::fix_of_odometry(&odom), f, "/o");
        let s = if i % 10 == 0 { &bad_scan } else { &scan };
        if i % 10 != 1 {
            scans.put(frames::ranges_of_scan(s), f, "/s");
        }
        // the cycle
        let fix = fixes.latest().value.expect("fix").0;
        let st = uuv_ros2::state_of_fix(&fix, Some(&anchor), &mut unwrap, u64::from(i), i % 11);
        let r = scans.latest().value.expect("scan").0;
        let e = EnuState::of(&VehicleState { x_m: st.x_m, psi_rad: st.psi_rad, ..st });
        let t = frames::twist_of_guidance(&Guidance { yaw_delta_rad: 0.1, ..Default::default() });
        frames::scan_ranges_into(&r, &mut out);
        sink += st.x_m + e.yaw_rad + t.angular.z + f64::from(out[0]);
    }
    let after = allocations();
    assert_eq!(after - before, 0, "allocations in the cycle's work or the readers' validation");
    assert!(sink.is_finite());
    // the malformed scans (and only they) were counted: the warm-up's and the loop's
    let l = scans.latest();
    assert_eq!(l.rejected, 201);
    assert_eq!(fixes.latest().rejected, 0);
}
