//! The default configuration is today's tracker, bit for bit: the committed motion-aware
//! models (`models/motion*.safetensors`, model format version 2) run this tracker inside
//! their input assembly with the options of `robust.toml` absent (their defaults), and
//! their published figures were measured with the tracker before those options existed.
//! The digest below is of every output bit (tracks, and the velocities the predicted scans
//! move the clusters with) of runs of the mission vehicle through dynamic maps, as computed
//! by the tracker before the options were added (commit 4cb9c85) on x86-64 Linux.

mod common;

use common::{EIGHT_KNOTS, fly};
use uuv_sonar::dynamic_map;
use uuv_tracker::TrackerConfig;

/// FNV-1a over 64-bit words.
struct Digest(u64);

impl Digest {
    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x100_0000_01b3);
        }
    }
    fn f(&mut self, v: f64) {
        self.word(v.to_bits());
    }
}

fn digest(cfg: &TrackerConfig) -> (u64, usize) {
    let mut d = Digest(0xcbf2_9ce4_8422_2325);
    let mut tracks = 0usize;
    for seed in 0..6u64 {
        let map = dynamic_map(60, 30, EIGHT_KNOTS, seed);
        fly(
            &map,
            cfg.clone(),
            90,
            // A mission-like weave: 20 deg either side of north, switching every 12 s.
            |k, _| if (k / 12).is_multiple_of(2) { 20.0 } else { -20.0 },
            |dec| {
                let set = dec.tracker.tracks();
                d.word(set.scan);
                d.word(u64::from(set.count));
                d.word(u64::from(set.clusters));
                for t in set.tracks() {
                    tracks += 1;
                    d.word(u64::from(t.id));
                    d.word(u64::from(t.status));
                    for v in [t.x_m, t.y_m, t.vx_mps, t.vy_mps, t.age_s, t.time_since_update_s] {
                        d.f(v);
                    }
                    for row in t.covariance {
                        for v in row {
                            d.f(v);
                        }
                    }
                    d.word(u64::from(t.hits));
                    d.word(u64::from(t.misses));
                    d.f(t.extent_m);
                    d.f(t.radius_m);
                }
                for ci in 0..dec.tracker.segmentation().clusters().len() {
                    match dec.tracker.cluster_velocity(ci, 2) {
                        Some(v) => {
                            d.f(v[0]);
                            d.f(v[1]);
                        }
                        None => d.word(u64::MAX),
                    }
                }
            },
        );
    }
    (d.0, tracks)
}

#[test]
fn default_configuration_reproduces_the_tracker_the_committed_models_were_measured_with() {
    let (h, tracks) = digest(&TrackerConfig::default());
    println!("FIGURE compat digest {h:#018x} over {tracks} track-scans");
    assert!(tracks > 500, "the runs exercise the tracker: {tracks} track-scans");
    assert_eq!(h, 0x36c0_c762_8eb5_3e41, "digest of the default configuration's outputs");
    // The digest sees the options: the shipped robust setting changes the outputs.
    let (robust, _) = digest(&common::robust());
    assert_ne!(robust, h, "robust.toml changes the tracks of these runs");
}
